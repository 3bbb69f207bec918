"""Feature accuracy on synthetic hands with known tips, axes, palm sides and wrist."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from features_synth_hands import (
    angle_diff_deg,
    dist_to_polyline,
    draw,
    draw_cv2,
    five_finger,
    line_of,
    ragged,
    two_finger,
)

from torchhand.features import extract_features, fit_line


def _match(feat, n, hand):
    """For each true finger, the index of the slot whose tip is nearest (all must be found)."""
    v = feat.valid[n].numpy()
    tips = feat.tip[n].numpy()
    assert v.sum() == len(hand.fingers), f"found {v.sum()} fingers, expected {len(hand.fingers)}"
    out = []
    for f in hand.fingers:
        d = np.where(v, np.linalg.norm(tips - hand.tip(f), axis=1), np.inf)
        out.append(int(d.argmin()))
    assert len(set(out)) == len(out), "two true fingers matched one protrusion"
    return out


def _line_err(alpha, rho, p0, p1):
    """Angle error (deg), |ρ| error (px) and the largest distance of p0, p1 from the line."""
    ta, tr = line_of(p0, p1)
    d = np.array([math.cos(alpha), math.sin(alpha)])
    n = np.array([-d[1], d[0]])
    m = -rho * n  # the line's point nearest the origin
    off = max(abs((p0 - m) @ n), abs((p1 - m) @ n))
    return angle_diff_deg(alpha, ta), abs(rho - tr), off


def _check_straight(feat, n, hand, rho_tol=2.0, tip_tol=2.0, cl_tol=1.5, ends=True):
    slots = _match(feat, n, hand)
    for f, k in zip(hand.fingers, slots):
        joints, _ = hand.joints(f)
        tip = hand.tip(f)
        assert np.linalg.norm(feat.tip[n, k].numpy() - tip) <= tip_tol
        if any(b != 0 for b in f.bends_deg[1:]):
            continue  # bent: checked per segment elsewhere
        a, r = feat.axis[n, k].tolist()
        ang, drho, off = _line_err(a, r, joints[0], tip)
        assert ang <= 3.0
        assert drho <= rho_tol or off <= 2.0  # ρ, or (ragged) the line passes within 2 px
        cl = feat.centreline[n, k][feat.centreline_valid[n, k]].numpy()
        if not ends:  # base and tip are features of their own, with their own tolerance
            cl = cl[1:-1]  # (fingers merged near their bases by a closed 1 px gap move the
            # base along the axis: not checked then)
        far = joints[0] + 50.0 * (joints[0] - tip) / np.linalg.norm(joints[0] - tip)
        assert dist_to_polyline(cl, np.stack([far, tip])).max() <= cl_tol  # to the axis line
        # the base: where the silhouette's finger ends, which rounded or merged webs move
        # along the axis by a few px (a thumb's model base lies inside the palm: not checked)
        if ends and f.base_y is None:
            assert np.linalg.norm(feat.base[n, k].numpy() - joints[0]) <= 7.0, f
        assert feat.width[n, k].item() == pytest.approx(f.thickness, abs=1.5)


@pytest.mark.parametrize("angle", [0.0, 60.0, -60.0, 25.0])
def test_two_fingers_at_angles(angle):
    hand = two_finger(angle)
    feat = extract_features(draw(hand)[None])
    _check_straight(feat, 0, hand)
    c = hand.palm_corners()
    for side, (p0, p1) in enumerate([(c[0], c[3]), (c[1], c[2])]):  # left, right; wrist → fingers
        assert feat.palm_lines_valid[0, side]
        a, r = feat.palm_lines[0, side].tolist()
        ang, drho, _ = _line_err(a, r, p0, p1)
        assert ang <= 1.0 and drho <= 1.5
    assert feat.wrist_valid[0]
    assert np.linalg.norm(feat.wrist[0].numpy() - np.array(hand.wrist)) <= 2.0
    assert not feat.forearm[0]
    u = hand.frame()[2]
    assert float(feat.direction[0].numpy() @ u) > math.cos(math.radians(5))
    # slots run left → right across the hand
    assert feat.tip[0, 0].numpy() @ hand.frame()[1] < feat.tip[0, 1].numpy() @ hand.frame()[1]


def test_five_fingers_with_thumb_rotated():
    hands = [five_finger(0.0), five_finger(60.0), five_finger(-60.0)]
    feat = extract_features(np.stack([draw(h) for h in hands]))
    for n, hand in enumerate(hands):
        _check_straight(feat, n, hand)
        # the thumb (finger 0, left side) comes first in the left → right order
        assert _match(feat, n, hand) == [0, 1, 2, 3, 4]
        assert feat.palm_lines_valid[n].all()
        assert np.linalg.norm(feat.wrist[n].numpy() - np.array(hand.wrist)) <= 2.0


def test_drawn_with_opencv_primitives():
    """OpenCV fills about half a pixel wider than the exact shapes; still within tolerance."""
    hands = [two_finger(10.0), five_finger(-30.0)]
    feat = extract_features(np.stack([draw_cv2(h) for h in hands]))
    for n, hand in enumerate(hands):
        _check_straight(feat, n, hand, ends=False)


def test_bent_fingers_per_segment():
    hand = two_finger(-15.0, bends=((0, 22, 18), (0, 25, 20)))
    feat = extract_features(draw(hand)[None])
    slots = _match(feat, 0, hand)
    for f, k in zip(hand.fingers, slots):
        joints, _ = hand.joints(f)
        tip = hand.tip(f)
        assert np.linalg.norm(feat.tip[0, k].numpy() - tip) <= 2.0
        cl = feat.centreline[0, k].numpy()
        truth = np.concatenate([joints, tip[None]])
        back = joints[0] + 10.0 * (joints[0] - joints[1]) / np.linalg.norm(joints[0] - joints[1])
        assert dist_to_polyline(cl, np.concatenate([back[None], truth])).max() <= 1.5
        # cut the centreline at the joints (by arc length) and fit each piece, as the lead would
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(cl, axis=0), axis=1))])
        ends = np.cumsum([0.0, *f.lengths])
        ends[-1] += 0.5 * f.thickness
        dense = torch.tensor(np.stack([np.interp(np.linspace(0, s[-1], 200), s, cl[:, i])
                                       for i in range(2)], 1))
        sd = np.linspace(0, s[-1], 200)
        for j in range(len(f.lengths)):
            margin = 0.5 * f.thickness
            sel = (sd > ends[j] + margin) & (sd < ends[j + 1] - margin)
            a, r, _ = fit_line(dense, torch.tensor(sel, dtype=torch.float64))
            ang, _, off = _line_err(a.item(), r.item(), truth[j], truth[j + 1])
            assert ang <= 3.0 and off <= 2.0, (j, ang, off)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ragged_edges(seed):
    hands = [two_finger(40.0), five_finger(-20.0)]
    masks = np.stack([ragged(draw(h), seed) for h in hands])
    feat = extract_features(masks)
    for n, hand in enumerate(hands):
        _check_straight(feat, n, hand, ends=False)
        assert feat.palm_lines_valid[n].all()


def test_holes_blobs_and_a_missing_finger():
    hand = five_finger(15.0, drop=(3,))
    m = draw(hand).astype(np.uint8)
    pc = hand.to_img(0.0, 35.0)
    cv2.circle(m, tuple(int(v) for v in pc), 6, 0, -1)  # hole in the palm
    cv2.circle(m, tuple(int(v) for v in pc + [14, -3]), 3, 0, -1)
    cv2.circle(m, (20, 20), 5, 1, -1)  # stray blobs
    cv2.rectangle(m, (290, 200), (300, 205), 1, -1)
    m[230, 10] = 1
    feat = extract_features(m[None])
    _check_straight(feat, 0, hand)
    assert feat.n_fingers[0] == 4
    clean = feat.masks[0].numpy()
    assert clean[int(pc[1]), int(pc[0])] and not clean[20, 20]


@pytest.mark.parametrize("width", [30.0, 50.0])
def test_forearm_is_flagged_not_a_finger(width):
    hand = two_finger(-10.0, forearm_w=width, wrist=(165.0, 205.0))
    feat = extract_features(draw(hand)[None])
    assert feat.forearm[0]
    _check_straight(feat, 0, hand)  # exactly the two fingers
    assert feat.wrist_valid[0]
    assert np.linalg.norm(feat.wrist[0].numpy() - np.array(hand.wrist)) <= 3.0
