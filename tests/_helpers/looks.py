"""Checks every look renderer of ``torchhand.synth`` must pass (the tapered and ellipsoid hands)."""

from __future__ import annotations

import numpy as np

from torchhand.model.symmetry import mirror_symmetry

__all__ = ["check_mirror_drawn_alike", "check_seeded_ragged_and_hidden"]


def check_seeded_ragged_and_hidden(render, m, x, H: int, W: int) -> np.ndarray:
    """``render(m, x, H, W, seed=, ragged=, hide=)``: the same seed gives the same masks, the
    ragged ones differ from the clean ones on under 2 % of pixels, and hiding a finger in one
    frame removes it there and changes no other frame. Returns the ragged masks."""
    a = render(m, x, H, W, seed=5)
    np.testing.assert_array_equal(a, render(m, x, H, W, seed=5))
    clean = render(m, x, H, W, seed=5, ragged=False)
    assert 0 < (a != clean).mean() < 0.02
    hide = np.full(x.shape[:2], -1)
    hide[0, 1] = 0
    h = render(m, x, H, W, seed=5, ragged=False, hide=hide)
    assert h[0, 1].sum() < clean[0, 1].sum() - 200
    np.testing.assert_array_equal(np.delete(h.reshape(-1, H, W), 1, 0),
                                  np.delete(clean.reshape(-1, H, W), 1, 0))
    return a


def check_mirror_drawn_alike(render, m, x, H: int, W: int, **kw) -> None:
    """The experiment scores two_finger up to its mirror labelling: a renderer must draw both
    labellings alike (at most a few rounding pixels)."""
    sym = mirror_symmetry(m)
    a = render(m, x, H, W, seed=1, ragged=False, **kw)
    b = render(m, sym.apply(x), H, W, seed=1, ragged=False, **kw)
    assert (a != b).mean() < 1e-4
