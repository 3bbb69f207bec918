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


def energy_scene(name: str, seed: int, K: int):
    """The model file's hand (no corner cut), two sequences' second-frame masks (240×320,
    ragged) and K float64 candidates per sequence around the first frame's pose, joints
    jittered by ~0.1 rad: ``(base, masks (2, H, W), cand (2, K, n))``."""
    from torchhand.model import HandModel
    from torchhand.model.spec import load_spec
    from torchhand.synth import Motion, render_masks

    base = HandModel(load_spec(name))
    g = torch.Generator().manual_seed(seed)
    x = synthesize_motion(base, base.rough_shape().expand(2, -1), 2, g,
                          Motion(scale=0.8, wrist=(160., 215.)))
    masks = torch.from_numpy(render_masks(base, x[:, 1:], 240, 320, seed=0))[:, 0]
    cand = x[:, :1].expand(-1, K, -1).clone().to(torch.float64)
    th = base.layout.theta
    cand[..., th] += 0.1 * torch.randn(cand[..., th].shape, generator=g, dtype=torch.float64)
    return base, masks, cand
