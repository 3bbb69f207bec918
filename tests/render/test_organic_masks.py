"""The organic-looking silhouette renderer: output, seeding, and the geometry of each feature,
checked against the skeleton from ``camera_geometry``."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest
import torch

from torchhand.experiments.silhouettes import SilhouetteExperiment, experiment_motion, users_for
from torchhand.model import load_model
from torchhand.synth import (
    OrganicHand,
    axis_angle_to_quat,
    quat_mul,
    render_organic_masks,
    synthesize_motion,
)
from torchhand.synth.silhouettes import camera_geometry

F64 = torch.float64
_MODELS: dict = {}


def model(name: str):
    if name not in _MODELS:
        _MODELS[name] = load_model(name)
    return _MODELS[name]


def motion_states(name: str, seeds: int = 1, frames: int = 8, seed: int = 0):
    """(2 seeds, frames, n) states of the silhouette experiment's motion (both users)."""
    m = model(name)
    shapes = m.full_shape(torch.cat([torch.tensor(v, dtype=F64).expand(seeds, -1)
                                     for v in users_for(m).values()]))
    g = torch.Generator().manual_seed(seed)
    return synthesize_motion(m, shapes, frames, g, experiment_motion(SilhouetteExperiment()))


def facing(name: str, theta_deg=None, *, scale: float = 1.0, t=(160.0, 215.0), yaw: float = 0.0):
    """(1, 1, n) a state with the palm facing the camera, fingers pointing up the image."""
    m = model(name)
    L = m.layout
    x = torch.zeros(1, 1, m.n, dtype=F64)
    x[..., L.shape] = m.full_shape(torch.tensor(next(iter(users_for(m).values())), dtype=F64))
    x[..., L.t] = torch.tensor(t, dtype=F64)
    q = quat_mul(torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=F64),
                 axis_angle_to_quat(torch.tensor([0.0, math.radians(yaw), 0.0], dtype=F64)))
    x[..., L.q] = q * math.sqrt(scale)
    if theta_deg is not None:
        x[..., L.theta] = torch.tensor(theta_deg, dtype=F64).deg2rad()
    return x


def geometry(name: str, x):
    """Image positions (M, P, 2) of the FK points, px_per_model (M,)."""
    pts, _, t, s = camera_geometry(model(name), x.reshape(-1, x.shape[-1]))
    return pts[..., :2] + t[:, None], s


def chain(name: str, f: int) -> list[int]:
    """Point indices of finger f's base, joints and tip."""
    links = model(name).links
    ks = np.flatnonzero(links.finger.numpy() == f)
    return [int(links.start[ks[0]])] + [int(e) for e in links.end[ks]]


def at(mask: np.ndarray, p) -> int:
    """The mask's value at the pixel nearest the image point p (x, y)."""
    return int(mask[round(p[1]), round(p[0])])


def bone_samples(name: str, x, n: int = 21) -> list[np.ndarray]:
    """Per finger, (M, links * n, 2) image points along its bones, tip included."""
    P, _ = geometry(name, x)
    u = np.linspace(0.0, 1.0, n)[None, None, :, None]
    out = []
    for f in range(len(model(name).spec.fingers)):
        C = P[:, chain(name, f)]
        seg = C[:, :-1, None] + u * (C[:, 1:, None] - C[:, :-1, None])
        out.append(seg.reshape(len(C), -1, 2))
    return out


# --------------------------------------------------------------------------- output


def test_shape_dtype_values():
    x = motion_states("two_finger", frames=4)
    masks = render_organic_masks(model("two_finger"), x, seed=0)
    assert masks.shape == (2, 4, 240, 320) and masks.dtype == np.uint8
    assert set(np.unique(masks)) <= {0, 1}
    area = masks.sum((-2, -1))
    assert (area > 2000).all() and (area < 0.5 * 240 * 320).all()
    small = render_organic_masks(model("two_finger"), facing("two_finger", scale=0.4,
                                                             t=(80.0, 100.0)),
                                 120, 160, seed=0, supersample=1)
    assert small.shape == (1, 1, 120, 160) and set(np.unique(small)) == {0, 1}


def test_seeded_and_noise_only_at_edges():
    x = motion_states("two_finger", frames=6)
    m = model("two_finger")
    a = render_organic_masks(m, x, seed=5)
    assert np.array_equal(a, render_organic_masks(m, x, seed=5))
    b = render_organic_masks(m, x, seed=6)
    diff = a != b
    assert diff.any()
    # every pixel that differs has both values within 2 px of it in both masks: an edge pixel
    win = np.lib.stride_tricks.sliding_window_view(np.pad(a, ((0, 0), (0, 0), (2, 2), (2, 2))),
                                                   (5, 5), axis=(-2, -1))
    edge = (win.max((-2, -1)) == 1) & (win.min((-2, -1)) == 0)
    assert edge[diff].all()
    assert diff.sum() < 0.2 * edge.sum()
    # without the noise field the seed plays no part
    quiet = OrganicHand(edge_noise=0.0)
    assert np.array_equal(render_organic_masks(m, x, seed=1, look=quiet),
                          render_organic_masks(m, x, seed=2, look=quiet))


def test_region_of_interest_and_clipping_match_a_larger_canvas():
    """A hand running off the image is the crop of the same hand on a larger canvas."""
    look = OrganicHand(edge_noise=0.0)
    m = model("five_finger")
    x = motion_states("five_finger", frames=3)
    x[..., m.layout.t] -= torch.tensor([120.0, 60.0], dtype=F64)     # off the top-left corner
    small = render_organic_masks(m, x, seed=0, look=look)
    x2 = x.clone()
    x2[..., m.layout.t] += torch.tensor([100.0, 80.0], dtype=F64)
    big = render_organic_masks(m, x2, 400, 500, seed=0, look=look)
    assert small.any() and small.sum() < big.sum()
    assert np.array_equal(small, big[..., 80:320, 100:420])


# --------------------------------------------------------------------------- fingers


@pytest.mark.parametrize("name", ["two_finger", "five_finger"])
def test_bone_points_inside(name):
    x = motion_states(name, frames=10, seed=3)
    masks = render_organic_masks(model(name), x, seed=0).reshape(-1, 240, 320)
    for pts in bone_samples(name, x):
        p = np.rint(pts).astype(int)
        inside = (p[..., 0] >= 0) & (p[..., 0] < 320) & (p[..., 1] >= 0) & (p[..., 1] < 240)
        assert inside.mean() > 0.5
        i = np.broadcast_to(np.arange(len(p))[:, None], inside.shape)
        assert (masks[i[inside], p[..., 1][inside], p[..., 0][inside]] == 1).all()


def test_finger_width_follows_thickness():
    """Across the middle of a straight proximal link the mask is the link's thickness wide."""
    x = facing("two_finger", scale=1.5, t=(160.0, 330.0))
    m = model("two_finger")
    mask = render_organic_masks(m, x, 400, 320, seed=0, look=OrganicHand(edge_noise=0.0))[0, 0]
    P, s = geometry("two_finger", x)
    c = chain("two_finger", 1)
    mid = 0.5 * (P[0, c[0]] + P[0, c[1]])         # the link is vertical: measure the row
    row = mask[round(mid[1])]
    xs = np.flatnonzero(row)
    seg = xs[np.abs(xs - mid[0]) < 20]
    width = seg.max() - seg.min() + 1
    assert abs(width - float(m.links.thickness[3]) * s[0]) <= 1.5


def test_finger_bent_toward_camera_foreshortens():
    """A finger flexed 90° at its base points along the line of sight: its swept spheres
    overlap in a single disc at the base (no webbing here, which would reach up the other
    finger's side)."""
    name = "two_finger"
    m = model(name)
    look = OrganicHand(web=0.0)
    straight = facing(name)
    bent = facing(name, [0, 90, 0, 0, 0, 0, 0, 0])
    a = render_organic_masks(m, straight, seed=0, look=look)[0, 0]
    b = render_organic_masks(m, bent, seed=0, look=look)[0, 0]
    P, s = geometry(name, bent)
    c = chain(name, 0)
    Ps, _ = geometry(name, straight)
    assert at(a, Ps[0, c[-1]]) == 1 and at(b, Ps[0, c[-1]]) == 0
    assert np.allclose(P[0, c, 1], P[0, c[0], 1], atol=1e-6)      # all points on the base
    # pixels above the palm's top edge belonging to finger 0 lie within its disc
    top = P[0, c[0], 1]
    other = P[0, chain(name, 1)[0], 0]
    ys, xs = np.nonzero(b[: int(top) - 2])
    near0 = np.abs(xs - P[0, c[0], 0]) < np.abs(xs - other)
    d = np.hypot(xs[near0] - P[0, c[0], 0], ys[near0] - P[0, c[0], 1])
    r_max = 0.5 * float(m.links.thickness[0]) * (1 + OrganicHand().knuckle) * s[0]
    assert near0.any() and d.max() <= r_max + 1.5
    assert b.sum() < a.sum() - 0.5 * 100 * 14 * s[0] ** 2


def test_fingertip_is_pointed():
    """The mask runs past the FK tip by about the small end disc, not a full radius."""
    name = "two_finger"
    m = model(name)
    x = facing(name, scale=1.5, t=(160.0, 330.0))
    look = OrganicHand(edge_noise=0.0)
    mask = render_organic_masks(m, x, 400, 320, seed=0, look=look)[0, 0]
    P, s = geometry(name, x)
    tip = P[0, chain(name, 1)[-1]]
    col = mask[:, round(tip[0])]
    overshoot = tip[1] - np.flatnonzero(col)[0]
    r_end = 0.5 * float(m.links.thickness[5]) * look.taper * look.tip_radius * s[0]
    r_full = 0.5 * float(m.links.thickness[5]) * s[0]
    assert abs(overshoot - r_end) <= 1.0 and overshoot < 0.6 * r_full
    # and a plain round end (no fingertip shaping) runs past by the tapered radius
    plain = render_organic_masks(m, x, 400, 320, seed=0,
                                 look=OrganicHand(edge_noise=0.0, tip_length=0.0))[0, 0]
    over_plain = tip[1] - np.flatnonzero(plain[:, round(tip[0])])[0]
    assert abs(over_plain - r_end / look.tip_radius) <= 1.0


def test_hide_removes_the_finger():
    name = "two_finger"
    m = model(name)
    x = facing(name)
    full = render_organic_masks(m, x, seed=0)[0, 0]
    hidden = render_organic_masks(m, x, seed=0, hide=np.array([[1]]))[0, 0]
    P, s = geometry(name, x)
    tip1, tip0 = P[0, chain(name, 1)[-1]], P[0, chain(name, 0)[-1]]
    assert at(full, tip1) == 1 and at(hidden, tip1) == 0 and at(hidden, tip0) == 1
    finger_area = sum(float(m.links.thickness[k]) * float(x[0, 0, m.layout.r][k])
                      for k in (3, 4, 5)) * s[0] ** 2
    assert full.sum() - hidden.sum() > 0.7 * finger_area
    assert not (hidden & ~full).any()
    # realistic frames: each hidden finger only removes pixels, and always some
    xs = motion_states(name, frames=5)
    base = render_organic_masks(m, xs, seed=2)
    for f in range(2):
        h = np.full((2, 5), f)
        h[0, 0] = -1
        got = render_organic_masks(m, xs, seed=2, hide=h)
        assert np.array_equal(got[0, 0], base[0, 0])
        assert not (got & ~base).any()
        drop = base.sum((-2, -1)) - got.sum((-2, -1))
        assert (drop.reshape(-1)[1:] > 0).all()


# --------------------------------------------------------------------------- webbing


def test_webbing_between_fingers():
    name = "two_finger"
    m = model(name)
    x = facing(name)                        # straight, parallel fingers 13 units apart
    look = OrganicHand()
    P, _ = geometry(name, x)
    a, b = chain(name, 0), chain(name, 1)

    def between(mask, u):
        pa = P[0, a[0]] + u * (P[0, a[1]] - P[0, a[0]])
        pb = P[0, b[0]] + u * (P[0, b[1]] - P[0, b[0]])
        w = np.linspace(0.3, 0.7, 9)[:, None]
        return [at(mask, p) for p in pa + w * (pb - pa)]

    web = render_organic_masks(m, x, seed=0, look=look)[0, 0]
    bare = render_organic_masks(m, x, seed=0, look=OrganicHand(web=0.0))[0, 0]
    assert all(v == 1 for v in between(web, 0.06))       # just above the palm's top edge
    assert all(v == 0 for v in between(bare, 0.06))      # (the fingers alone leave it open)
    assert all(v == 0 for v in between(web, 0.6))        # well above the web
    # the gap opens above the palm: at the middle, web * (1 - sag) of the proximal length
    mid = 0.5 * (P[0, a[0]] + P[0, b[0]])
    col = web[: round(mid[1]) + 1, round(mid[0])]
    gap_bottom = np.flatnonzero(col == 0)[-1]
    length = float(np.linalg.norm(P[0, a[1]] - P[0, a[0]]))
    expect = look.web * (1 - look.web_sag) * length
    assert abs((mid[1] - gap_bottom) - expect) <= 2.0
    # a hidden finger takes its webbing with it
    hidden = render_organic_masks(m, x, seed=0, look=look, hide=np.array([[0]]))[0, 0]
    assert all(v == 0 for v in between(hidden, 0.06)[3:])


# --------------------------------------------------------------------------- palm, wrist


def _palm_rows(look, eta):
    """Mask widths across a palm facing the camera at palm heights eta, and the palm's size."""
    name = "two_finger"
    m = model(name)
    x = facing(name, scale=1.5, t=(160.0, 330.0))
    mask = render_organic_masks(m, x, 400, 320, seed=0, look=look)[0, 0]
    P, s = geometry(name, x)
    wrist, top = P[0, 0], P[0, chain(name, 0)[0], 1]
    widths = []
    for e in eta:
        row = mask[round(wrist[1] + e * (top - wrist[1]))]
        widths.append(int(row.sum()))
    rw, rh = (float(v) for v in x[0, 0, m.layout.palm][:2])
    return np.array(widths), rw * s[0], rh * s[0]


def test_palm_is_a_trapezoid_widening_toward_the_fingers():
    look = OrganicHand(edge_noise=0.0, wrist_length=0.0)
    eta = np.array([0.3, 0.5, 0.7])
    widths, W, _ = _palm_rows(look, eta)
    expect = W * (look.palm_wrist + (1 - look.palm_wrist) * eta) \
        + 8 * look.palm_bulge * W * eta * (1 - eta)
    assert np.abs(widths - expect).max() <= 1.5
    assert widths[0] < widths[2] - 0.5 * (1 - look.palm_wrist) * 0.4 * W
    # a rectangular palm is as wide at both heights
    box, _, _ = _palm_rows(OrganicHand(edge_noise=0.0, wrist_length=0.0, palm_wrist=1.0,
                                       palm_bulge=0.0), eta)
    assert np.abs(box - W).max() <= 1.0


def test_palm_corners_are_rounded():
    look = OrganicHand(edge_noise=0.0, wrist_length=0.0)
    (w0, w1), W, _ = _palm_rows(look, np.array([0.01, 0.99]))
    hw = np.array([look.palm_wrist, 1.0]) * W
    # a fillet of radius rho cuts about 2 * (rho - sqrt(rho^2 - (rho - d)^2)) off at depth d
    assert (np.array([w0, w1]) < hw - 0.3 * look.palm_corner * W).all()


def test_wrist_stub():
    name = "two_finger"
    m = model(name)
    x = facing(name, scale=1.0, t=(160.0, 170.0))
    P, s = geometry(name, x)
    rw, rh = (float(v) * s[0] for v in x[0, 0, m.layout.palm][:2])
    wrist = P[0, 0]
    with_stub = render_organic_masks(m, x, seed=0)[0, 0]
    without = render_organic_masks(m, x, seed=0, look=OrganicHand(wrist_length=0.0))[0, 0]
    longer = render_organic_masks(m, x, seed=0, look=OrganicHand(wrist_length=0.8))[0, 0]
    below = wrist + (0.0, 0.2 * rh)                # image y grows away from the fingers
    assert at(with_stub, below) == 1 and at(without, below) == 0
    assert at(with_stub, wrist + (0.0, 0.4 * rh + 3)) == 0
    assert at(longer, wrist + (0.0, 0.7 * rh)) == 1
    for side in (-1, 1):                             # narrower than the palm
        assert at(with_stub, below + (side * 0.34 * rw, 0.0)) == 1
        assert at(with_stub, below + (side * 0.42 * rw, 0.0)) == 0
    assert not (without & ~with_stub).any()


def test_palm_seen_edge_on_has_its_thickness():
    name = "two_finger"
    m = model(name)
    x = facing(name, yaw=90.0, t=(160.0, 215.0))
    mask = render_organic_masks(m, x, seed=0, look=OrganicHand(edge_noise=0.0))[0, 0]
    P, s = geometry(name, x)
    rh, rd = (float(v) * s[0] for v in x[0, 0, m.layout.palm][1:3])
    row = mask[round(P[0, 0, 1] - 0.5 * rh)]
    assert abs(row.sum() - rd) <= 1.5


# --------------------------------------------------------------------------- five fingers


def test_five_finger_renders():
    name = "five_finger"
    m = model(name)
    theta = [20, 20, 20, 20, -10, 0, 0, 0, 0, 0, 0, 0, 5, 0, 0, 0, 15, 0, 0, 0]
    x = facing(name, theta)
    mask = render_organic_masks(m, x, seed=0)[0, 0]
    P, _ = geometry(name, x)
    for f in range(5):
        assert at(mask, P[0, chain(name, f)[-1]]) == 1
        hid = render_organic_masks(m, x, seed=0, hide=np.array([[f]]))[0, 0]
        assert hid.sum() < mask.sum()
    thumb_tip = P[0, chain(name, 0)[-1]]
    assert at(render_organic_masks(m, x, seed=0, hide=np.array([[0]]))[0, 0], thumb_tip) == 0
    xs = motion_states(name, frames=3)
    assert render_organic_masks(m, xs, seed=0).shape == (2, 3, 240, 320)


# --------------------------------------------------------------------------- validation


_BAD = {
    "knuckle": -0.1, "knuckle_width": 0.0, "taper": 1.2, "tip_length": 1.0, "tip_radius": 0.0,
    "web": -0.2, "web_sag": 1.5, "palm_wrist": 0.0, "palm_bulge": 0.5, "palm_corner": 0.6,
    "palm_bevel": -1.0, "wrist_length": -0.1, "wrist_width": 0.0, "edge_noise": 0.5,
    "noise_scale": 0.0,
}


def test_every_field_is_checked():
    assert set(_BAD) == {f.name for f in fields(OrganicHand)}


@pytest.mark.parametrize("field", sorted(_BAD))
def test_validation_names_the_field(field):
    for bad in (_BAD[field], float("nan"), "0.1", True):
        with pytest.raises(ValueError, match=rf"OrganicHand\.{field}: expected .*got"):
            OrganicHand(**{field: bad})


def test_render_argument_errors():
    m = model("two_finger")
    x = facing("two_finger")
    with pytest.raises(ValueError, match="look"):
        render_organic_masks(m, x, seed=0, look="organic")
    with pytest.raises(ValueError, match="height"):
        render_organic_masks(m, x, 0, 320, seed=0)
    with pytest.raises(ValueError, match="seed"):
        render_organic_masks(m, x, seed=1.5)
    with pytest.raises(ValueError):
        render_organic_masks(m, x, seed=0, supersample=0)
    with pytest.raises(ValueError):
        render_organic_masks(m, x, seed=0, hide=np.zeros((2, 2), int))
    with pytest.raises(ValueError):
        render_organic_masks(m, x[0], seed=0)


def test_both_labellings_are_drawn_alike():
    """The experiment scores two_finger up to its mirror labelling (the fingers swapped under a
    reflection in depth): the organic hand, webbing included, must draw both alike."""
    from torchhand.model.symmetry import mirror_symmetry

    m = model("two_finger")
    x = motion_states("two_finger", seeds=2, frames=6)
    clean = OrganicHand(edge_noise=0.0)
    a = render_organic_masks(m, x, 240, 320, seed=1, look=clean)
    b = render_organic_masks(m, mirror_symmetry(m).apply(x), 240, 320, seed=1, look=clean)
    assert a.sum() > 1000 * a.shape[0] * a.shape[1]
    assert (a != b).mean() < 1e-4
