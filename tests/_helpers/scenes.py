"""States of the silhouette experiment's motion and view, for tests that render them."""

from __future__ import annotations

import torch

from torchhand.experiments.paper import USERS
from torchhand.experiments.silhouettes import SilhouetteExperiment, experiment_motion
from torchhand.model.hand import load_model
from torchhand.synth import synthesize_motion

__all__ = ["experiment_states", "tracked_model"]


def tracked_model(name: str = "two_finger"):
    """The model a default :class:`~torchhand.track.SilhouetteTracker` tracks: the model
    file's, its palm's corner cut estimated (``PipelineConfig.palm_corner``, the state rc)."""
    from torchhand.track import PipelineConfig

    initial, lo, hi = PipelineConfig().palm_corner
    return load_model(name).with_palm_corner(initial, (lo, hi))


def experiment_states(user: str, B: int, T: int, seed: int, every: int = 1):
    """``(two_finger model, x (B, ⌈T / every⌉, n))``: B sequences of the paper user ``user``,
    T frames of the experiment's motion, every ``every``-th kept."""
    m = load_model("two_finger")
    shape = torch.tensor(USERS[user], dtype=torch.float64).expand(B, -1)
    x = synthesize_motion(m, shape, T, torch.Generator().manual_seed(seed),
                          experiment_motion(SilhouetteExperiment()))
    return m, x[:, ::every]
