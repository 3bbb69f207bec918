"""The silhouette experiment end to end on a tiny setting: every user's metrics, both
coverages."""

from __future__ import annotations

from dataclasses import replace

import torch

from torchhand.coarse.search import CoarseConfig
from torchhand.experiments.silhouettes import SilhouetteExperiment, run_silhouette_experiment
from torchhand.model import load_model
from torchhand.synth import Motion, render_masks, synthesize_motion
from torchhand.track import PipelineConfig, SilhouetteTracker

SMALL = PipelineConfig(coarse=CoarseConfig(candidates=24, init_candidates=192, keep=4,
                                           refine_steps=1), init_block_draws=8, init_starts=2,
                       track_block_draws=6, track_refine_steps=2, track_palm_turns=2)


def test_experiment_reports_both_coverages_per_user():
    exp = SilhouetteExperiment(seeds=1, frames=3, models=("two_finger",), pipeline=SMALL)
    res = run_silhouette_experiment(exp)
    assert set(res["two_finger"]) == {"r13_35", "r13_40"}
    for m in res["two_finger"].values():
        for key in ("joint_rmse_deg", "r13_abs_err_median_px", "r13_coverage_2sigma",
                    "r13_coverage_2sigma_filter", "candidate_recall"):
            assert 0 <= m[key] < float("inf"), key
    assert res["settings"]["pipeline"]["persistent_outline_px"] == SMALL.persistent_outline_px
    from torchhand.experiments.silhouettes import COVERAGE_K
    for m in res["two_finger"].values():  # the calibration curve: rising, through the 2σ one
        curve = m["joint_coverage_by_k"]
        assert len(curve) == len(COVERAGE_K) and curve == sorted(curve)
        assert curve[COVERAGE_K.index(2.0)] == m["joint_coverage_2sigma"]
        assert m["joint_coverage_by_k_filter"][COVERAGE_K.index(2.0)] == \
            m["joint_coverage_2sigma_filter"]
    from torchhand.experiments.silhouettes import RECALL_DEG
    for m in res["two_finger"].values():  # the recall curve: rising, through the 10° one
        curve = m["candidate_recall_by_deg"]
        assert len(curve) == len(RECALL_DEG) and curve == sorted(curve)
        assert curve[RECALL_DEG.index(10.0)] == m["candidate_recall"]


def test_a_tracks_sequences_are_sliced_in_every_field():
    model = load_model("two_finger")
    g = torch.Generator().manual_seed(0)
    x = synthesize_motion(model, model.rough_shape().expand(3, -1), 2, g,
                          Motion(scale=0.8, wrist=(160.0, 215.0)))
    masks = torch.from_numpy(render_masks(model, x, 240, 320, seed=0, ragged=False))
    # untruncated, the reported σ is the filter's own widened (truncating both can shrink
    # the wider one a little more where a constraint cuts it)
    cfg = replace(SMALL, tracker=replace(SMALL.tracker, report_truncated=False))
    track = SilhouetteTracker(model, cfg).track(masks, keep_cov=True)
    assert (track.std >= track.filter_std - 1e-6).all()
    assert (track.std[..., model.layout.shape] > track.filter_std[..., model.layout.shape]).all()
    sub = track.sequences(slice(1, 3))
    for name in ("mean", "std", "filter_std", "cov", "candidates", "n_live", "fingers_seen"):
        assert torch.equal(getattr(sub, name), getattr(track, name)[1:3]), name
    assert sub.seconds == track.seconds


def test_image_scale_scales_the_scene_with_the_image():
    """``image_scale`` R: the hand's image scale, wrist and drift × R, the masks R times the
    size, so the tracker sees a larger hand and resamples it (R = 1: the scene as before)."""
    import dataclasses

    import pytest

    from torchhand.experiments.silhouettes import experiment_motion

    base = experiment_motion(SilhouetteExperiment())
    assert (base.scale, base.wrist, base.wrist_drift_px) == (0.8, (160.0, 215.0), 10.0)
    two = experiment_motion(SilhouetteExperiment(image_scale=2.0))
    assert two == dataclasses.replace(base, scale=1.6, wrist=(320.0, 430.0),
                                      wrist_drift_px=20.0)
    with pytest.raises(ValueError, match="image_scale"):
        SilhouetteExperiment(image_scale=0.0)
    exp = SilhouetteExperiment(seeds=1, frames=2, hidden_frames=0, models=("two_finger",),
                               pipeline=SMALL, image_scale=2.0)
    res = run_silhouette_experiment(exp)
    assert res["settings"]["image_scale"] == 2.0
    assert all(0 <= m["r13_abs_err_median_px"] < float("inf") for m in res["two_finger"].values())


def _record_masks(monkeypatch) -> list:
    """The masks every ``SilhouetteTracker.track`` call of the experiment is given, in order."""
    import numpy as np

    from torchhand.experiments import silhouettes as S

    seen = []
    real_track = S.SilhouetteTracker.track

    def track(self, masks, *a, **kw):
        seen.append(np.asarray(masks))
        return real_track(self, masks, *a, **kw)

    monkeypatch.setattr(S.SilhouetteTracker, "track", track)
    return seen


def test_motion_speed_and_quarter_turns(monkeypatch):
    """``motion_speed`` V: every sweep and wobble V times as many cycles (1: the motion as
    before); ``quarter_turns`` K: the tracker sees the masks turned K quarter turns."""
    import dataclasses

    import numpy as np
    import pytest

    from torchhand.experiments import silhouettes as S

    base = S.experiment_motion(SilhouetteExperiment())
    assert base == S.experiment_motion(SilhouetteExperiment(motion_speed=1.0))
    fast = S.experiment_motion(SilhouetteExperiment(motion_speed=2.0))
    assert fast == dataclasses.replace(base, cycles=(2.2, 4.0), rotation_cycles=(0.6, 1.6))
    for bad in (dict(motion_speed=0.0), dict(quarter_turns=1.5),
                dict(hidden_frames=5, frames=4)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            SilhouetteExperiment(**bad)
    seen = _record_masks(monkeypatch)
    kw = dict(seeds=1, frames=2, hidden_frames=0, models=("two_finger",), pipeline=SMALL)
    plain = run_silhouette_experiment(SilhouetteExperiment(**kw))
    turned = run_silhouette_experiment(SilhouetteExperiment(quarter_turns=1, **kw))
    assert seen[1].shape == (2, 2, 320, 240)
    assert np.array_equal(seen[1], np.rot90(seen[0], 1, axes=(-2, -1)))
    assert turned["settings"]["quarter_turns"] == 1 and plain["settings"]["quarter_turns"] == 0
    assert all(np.isfinite(m["joint_rmse_deg"]) for m in turned["two_finger"].values())


def test_the_look_picks_the_renderer(monkeypatch):
    """An EllipsoidHand look renders with its renderer (the tracker sees its masks), is named
    in the settings, and a look of another kind is refused."""
    import numpy as np
    import pytest

    from torchhand.experiments import silhouettes as S
    from torchhand.synth import (EllipsoidHand, OrganicHand, TaperedHand,
                                 render_ellipsoid_masks, render_organic_masks)

    seen = _record_masks(monkeypatch)
    exp = SilhouetteExperiment(seeds=1, frames=2, hidden_frames=0, models=("two_finger",),
                               pipeline=SMALL, look=EllipsoidHand())
    res = run_silhouette_experiment(exp)
    model = load_model("two_finger")
    g = torch.Generator().manual_seed(exp.seed)
    shapes = torch.cat([torch.tensor(v, dtype=torch.float64)[None]
                        for v in S.users_for(model).values()])
    x = synthesize_motion(model, shapes, 2, g, S.experiment_motion(exp))
    want = render_ellipsoid_masks(model, x, 240, 320, seed=exp.seed + 2,
                                  hide=np.full((2, 2), -1), look=exp.look)
    assert np.array_equal(seen[0], want)
    assert res["settings"]["look_kind"] == "EllipsoidHand"
    assert all(np.isfinite(m["joint_rmse_deg"]) for m in res["two_finger"].values())
    with pytest.raises(TypeError, match="look"):
        SilhouetteExperiment(look="ellipsoids")
    # the organic hand (torchhand.synth.organic) through its renderer too
    seen.clear()
    exp = replace(exp, look=OrganicHand())
    res = run_silhouette_experiment(exp)
    want = render_organic_masks(model, x, 240, 320, seed=exp.seed + 2,
                                hide=np.full((2, 2), -1), look=exp.look)
    assert np.array_equal(seen[0], want) and not np.array_equal(want, render_ellipsoid_masks(
        model, x, 240, 320, seed=exp.seed + 2, hide=np.full((2, 2), -1)))
    assert res["settings"]["look_kind"] == "OrganicHand"
    with pytest.raises(ValueError, match="known_camera"):
        SilhouetteExperiment(look=TaperedHand(), known_camera=True)


def test_the_palm_orientation_error_is_the_rotation_between_the_palms():
    """A track equal to the truth but for its palm turned 12° about its normal and scaled by
    1.1 has joint RMSE 0 and a palm orientation error of 12° (the scale left out)."""
    import math
    from types import SimpleNamespace

    from torchhand.experiments.silhouettes import _metrics, experiment_motion
    from torchhand.synth.rotation import axis_angle_to_quat, quat_mul

    model = load_model("two_finger")
    L = model.layout
    x = synthesize_motion(model, model.rough_shape().expand(2, -1), 22,
                          torch.Generator().manual_seed(3),
                          experiment_motion(SilhouetteExperiment()))
    turn = axis_angle_to_quat(torch.tensor([0.0, 0.0, math.radians(12.0)], dtype=x.dtype))
    mean = x.clone()
    mean[..., L.q] = 1.1 * quat_mul(x[..., L.q], turn.expand_as(x[..., L.q]))
    B, T, _ = x.shape
    track = SimpleNamespace(mean=mean, std=torch.ones_like(mean), candidates=mean[:, :, None],
                            fingers_seen=torch.zeros(B, T), observed_rows=torch.zeros(B, T))
    m = _metrics(track, x, model)
    assert m["joint_rmse_deg"] == 0.0
    assert abs(m["palm_orientation_err_median_deg"] - 12.0) < 1e-6
    track.mean = x.float()  # no rotation reads as none, in float32 too
    assert _metrics(track, x.float(), model)["palm_orientation_err_median_deg"] < 1e-4
