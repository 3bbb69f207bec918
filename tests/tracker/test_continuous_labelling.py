"""One labelling of the fingers over a track (:mod:`torchhand.labelling`)."""

from __future__ import annotations

import math

import pytest
import torch

from torchhand.coarse.search import CoarseConfig
from torchhand.core.angles import wrap_angle
from torchhand.labelling import labelling_changes, relabel
from torchhand.model.camera import Camera
from torchhand.model.hand import load_model
from torchhand.model.symmetry import mirror_symmetry
from torchhand.synth import Motion, render_masks, synthesize_motion
from torchhand.track import PipelineConfig, SilhouetteTrack, SilhouetteTracker

F64 = torch.float64


@pytest.fixture(scope="module")
def model():
    return load_model("two_finger")


def _smooth_states(model, B: int, T: int, seed: int) -> torch.Tensor:
    """(B, T, n) a smooth motion: the truth a track should report in one labelling."""
    g = torch.Generator().manual_seed(seed)
    return synthesize_motion(model, model.rough_shape().expand(B, -1), T, g,
                             Motion(scale=0.8, wrist=(160.0, 215.0)))


def test_the_relabelling_is_a_signed_permutation_exactly(model):
    """``apply`` is linear (a signed permutation, q's block included): its Jacobian by
    autograd in float64 has one ±1 per row, ``signed_permutation`` reads it, and
    ``apply_cov`` is J C Jᵀ to the last bit."""
    sym = mirror_symmetry(model)
    n = model.layout.n
    x = torch.randn(n, dtype=F64, generator=torch.Generator().manual_seed(0))
    J = torch.autograd.functional.jacobian(sym.apply, x)
    assert torch.equal(J.abs().sum(1), torch.ones(n, dtype=F64))
    assert set(J.unique().tolist()) <= {-1.0, 0.0, 1.0}
    perm, sign = sym.signed_permutation(n)
    assert torch.equal(J[torch.arange(n), perm], sign)
    assert sorted(perm.tolist()) == list(range(n))  # a permutation
    A = torch.randn(4, n, n, dtype=F64, generator=torch.Generator().manual_seed(1))
    C = A @ A.mT
    assert torch.equal(sym.apply_cov(C), J @ C @ J.T)
    assert torch.equal(sym.apply_cov(sym.apply_cov(C)), C)  # an involution


def _track(mean: torch.Tensor, g: torch.Generator, K: int = 3) -> SilhouetteTrack:
    B, T, n = mean.shape
    A = torch.randn(B, T, n, n, dtype=F64, generator=g)
    zeros = torch.zeros(B, T)
    return SilhouetteTrack(
        mean=mean, std=torch.rand(B, T, n, dtype=F64, generator=g), n_live=zeros,
        spawned=zeros, rejected=zeros,
        candidates=mean[:, :, None] + 0.01 * torch.randn(B, T, K, n, dtype=F64, generator=g),
        coarse_energy=torch.rand(B, T, dtype=F64, generator=g), observed_rows=zeros,
        fingers_seen=zeros, cov=A @ A.mT, filter_std=torch.rand(B, T, n, dtype=F64, generator=g))


def test_a_track_that_passes_to_the_mirror_is_reported_in_one_labelling(model):
    """A smooth motion whose frames are given in a random labelling each (as a filter that
    passes between mirror hypotheses gives them) comes back smooth: the frames found are
    exactly those whose labelling differs from frame 0's, and relabelled, mean, candidates,
    σ and covariance are the smooth track's own (σ a permutation, the covariance J C Jᵀ of
    the mirror's Jacobian). A sequence gives alone what it gives in its batch; a track in one
    labelling already is left as it is."""
    sym = mirror_symmetry(model)
    L = model.layout
    B, T = 4, 30
    truth = _smooth_states(model, B, T, seed=3)
    g = torch.Generator().manual_seed(2)
    given = torch.rand(B, T, generator=g) < 0.4
    given[:, 0] = torch.tensor([False, True, False, True])  # frame 0 in either labelling
    given[2] = False  # one sequence never leaves frame 0's labelling
    smooth = _track(truth, g)
    shown = relabel(smooth, given, sym)  # as the filter gave it
    assert torch.equal(shown.relabelled, given)
    flips = labelling_changes(shown.mean, sym, L)
    assert torch.equal(flips, given ^ given[:, :1])
    assert not flips[2].any()
    out = relabel(shown, flips, sym)
    keep = given[:, :1]  # the report keeps frame 0's labelling
    ref = relabel(smooth, keep.expand(B, T), sym)
    for name in ("mean", "candidates", "std", "filter_std", "cov"):
        torch.testing.assert_close(getattr(out, name), getattr(ref, name), rtol=0, atol=0,
                                   msg=name)
    assert not labelling_changes(out.mean, sym, L).any()  # continuous from frame 0 on
    steps = wrap_angle(out.mean[:, 1:, L.theta] - out.mean[:, :-1, L.theta]).abs().amax(-1)
    assert float(steps.max()) < math.radians(15)  # the motion's own steps
    for b in range(B):
        alone = labelling_changes(shown.mean[b:b + 1], sym, L)
        assert torch.equal(alone[0], flips[b])


def _small(**changes) -> PipelineConfig:
    return PipelineConfig(coarse=CoarseConfig(candidates=24, init_candidates=192, keep=4,
                                              refine_steps=1), init_block_draws=8,
                          init_starts=2, track_block_draws=6, track_refine_steps=4,
                          track_palm_turns=4, kept_candidates=6, palm_corner=None, **changes)


@pytest.mark.parametrize("offline", [False, True])
def test_the_tracker_reports_each_frame_in_the_labelling_of_the_one_before(model, offline):
    """On real masks, the report with ``continuous_labelling`` is the filter's, frame by
    frame, as it is or its mirror (where ``relabelled``), never changing labelling between
    frames; with the option off, ``relabelled`` is None and the estimates are the filter's.
    Offline, the shape (the forward pass's last) is reported in every frame's labelling."""
    sym = mirror_symmetry(model)
    L = model.layout
    x = _smooth_states(model, 3, 8, seed=11)
    masks = torch.from_numpy(render_masks(model, x, 240, 320, seed=4))
    on = SilhouetteTracker(model, _small(offline=offline)).track(masks)
    off = SilhouetteTracker(model, _small(offline=offline, continuous_labelling=False)
                            ).track(masks)
    assert off.relabelled is None and on.relabelled.dtype == torch.bool
    assert not labelling_changes(on.mean, sym, L).any()
    r = on.relabelled
    assert r.any()  # the filter passes to the mirror here (else this would test nothing)
    if not offline:  # the filter is the same: the report is its estimate, or the mirror's
        assert torch.equal(on.mean[~r], off.mean[~r])
        assert torch.equal(on.mean[r], sym.apply(off.mean[r]))
        assert torch.equal(on.candidates[r], sym.apply(off.candidates[r]))
        assert torch.equal(on.coarse_energy, off.coarse_energy)
    else:
        assert torch.equal(on.mean[..., L.shape],
                           on.mean[:, -1:, L.shape].expand_as(on.mean[..., L.shape]))
    one = SilhouetteTracker(model, _small(offline=offline)).track(masks[1:2])
    for name in ("mean", "std", "candidates", "relabelled"):
        assert torch.equal(getattr(one, name)[0], getattr(on, name)[1]), name


def test_no_relabelling_without_the_symmetry(model):
    """A hand with a thumb has no mirror labelling, and a perspective camera shows the two
    labellings differently: neither is relabelled; the option must be a bool."""
    five = load_model("five_finger")
    assert SilhouetteTracker(five, _small())._relabelling is None
    persp = model.with_camera(Camera("perspective", focal_px=250.0,
                                     principal_point=(160.0, 120.0)))
    assert SilhouetteTracker(persp, _small())._relabelling is None
    assert SilhouetteTracker(model, _small())._relabelling is not None
    with pytest.raises(ValueError, match="PipelineConfig.continuous_labelling"):
        PipelineConfig(continuous_labelling=1)


def test_where_the_pose_is_its_own_mirror_the_link_lengths_decide(model):
    """A pose that is its own mirror (the palm turned so that the reflection maps it onto
    itself, both fingers bent alike, no abduction) shows nothing to choose a labelling by,
    but two fingers of different lengths swap their lengths in the mirror: a filter passing
    between the two labellings there is reported with each finger's lengths kept."""
    sym = mirror_symmetry(model)
    L = model.layout
    T = 12
    x = torch.zeros(1, T, L.n, dtype=F64)
    x[..., L.t] = torch.tensor([160.0, 200.0], dtype=F64)
    x[..., L.q] = torch.tensor([1.0, 0.0, 1.0, 0.0], dtype=F64) * 0.6  # q0 = q2, q1 = -q3
    bend = torch.linspace(0.1, 0.6, T, dtype=F64)
    for f in model.spec.fingers:
        for j in f.joints[1:]:  # flexions alike on both fingers; abductions 0
            x[0, :, L.index(j.name)] = bend
    r = model.rough_shape().clone()
    r[L.index("r13") - L.shape.start] += 4.0  # finger 1's tip link 4 px longer than finger 2's
    x[..., L.shape] = r
    pose = slice(L.t.start, L.theta.stop)
    assert torch.allclose(sym.apply(x)[..., pose], x[..., pose], atol=1e-12)  # its own mirror
    assert not torch.equal(sym.apply(x)[..., L.shape], x[..., L.shape])
    given = torch.zeros(1, T, dtype=torch.bool)
    given[0, [3, 4, 8]] = True
    g = torch.Generator().manual_seed(5)
    shown = relabel(_track(x, g), given, sym)
    flips = labelling_changes(shown.mean, sym, L)
    assert torch.equal(flips, given)
    out = relabel(shown, flips, sym)
    assert torch.equal(out.mean[..., L.shape], x[..., L.shape])
