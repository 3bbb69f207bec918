"""The tracker estimates the palm's corner cut (``PipelineConfig.palm_corner``, the state rc)
from silhouettes: toward the box where the palms drawn are boxes, toward the cut where they
are cut, its σ shrinking from the prior's."""

from __future__ import annotations

import torch

from tests._helpers.scenes import tracked_model
from torchhand.coarse.search import CoarseConfig
from torchhand.synth import Motion, render_masks, synthesize_motion
from torchhand.track import PipelineConfig, SilhouetteTracker


def test_the_corner_cut_moves_toward_the_one_drawn():
    model = tracked_model()  # rc starts at 0.1 with σ 0.1, within [0, 0.4]
    L = model.layout
    start = float(model.rough_shape()[-1])
    shape = model.rough_shape().expand(4, -1).clone()
    shape[:, -1] = torch.tensor([0.0, 0.0, 0.3, 0.3], dtype=shape.dtype)  # box, box, cut, cut
    x = synthesize_motion(model, shape, 10, torch.Generator().manual_seed(2),
                          Motion(scale=0.8, wrist=(160.0, 215.0)))
    masks = torch.from_numpy(render_masks(model, x, 240, 320, seed=0))
    cfg = PipelineConfig(coarse=CoarseConfig(candidates=24, init_candidates=192, keep=4,
                                             refine_steps=1), init_block_draws=8,
                         init_starts=2, track_block_draws=6, track_refine_steps=4,
                         track_palm_turns=4, kept_candidates=6)
    tracker = SilhouetteTracker(model, cfg)
    assert tracker.model is model  # a model that estimates its cut keeps its own range
    out = tracker.track(masks)
    rc, sd = out.mean[:, -1, L.corner.start], out.std[:, -1, L.corner.start]
    assert (rc[:2] < start - 0.05).all() and (rc[2:] > start + 0.1).all(), rc
    assert ((rc - shape[:, -1]).abs() < 0.1).all(), rc
    assert (sd < 0.5 * cfg.tracker.init_corner_std).all(), sd
    assert (rc >= -1e-6).all() and (rc <= 0.4 + 1e-6).all()  # truncated into its range
