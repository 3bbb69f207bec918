"""The no-grad fast path (torchhand.render.fast) against the general autograd path."""

from __future__ import annotations


import pytest
import torch

from tests._helpers.tolerances import TOL
from torchhand.experiments.paper import USERS
from torchhand.model.hand import load_model
from torchhand.render import prepare_target
from torchhand.render.fast import fast_tiled_sdf
from torchhand.render.primitives import Primitives
from torchhand.render.score import energy_of_primitives
from torchhand.render.soft import dense_sdf, general_tiled_sdf, grid_for, grid_primitives
from torchhand.synth import synthesize_motion
from torchhand.synth.silhouettes import render_masks

F64 = torch.float64


@pytest.fixture(scope="module", params=[0.0, 0.2], ids=["box", "cut_corners"])
def scene(request):
    """five_finger, 2 sequences × 6 candidates around a synthetic pose, masks at 0.5 scale on a
    grid that is not a whole number of tiles; the palm a box, or with its corners cut (five
    slabs instead of three)."""
    m = load_model("five_finger").with_palm_corner(request.param)
    x = synthesize_motion(m, m.rough_shape(), 36, torch.Generator().manual_seed(3))[:, ::6]
    x = x.expand(2, -1, -1).clone()
    x[1, :, 0] += 29.0
    target = torch.from_numpy(render_masks(m, x[:, :1], 100, 150, seed=1, scale=0.5)[:, 0])
    return m, x, target


def _with_grad(pr: Primitives) -> Primitives:
    return Primitives(*(t.detach().clone().requires_grad_(True) for t in
                        (pr.a, pr.b, pr.radius, pr.centre, pr.gen)), pr.finger)


def _dense(hand, tile, sdf, M, n_t, fill):
    out = sdf.new_full((M * n_t, sdf.shape[-1]), fill)
    out[hand * n_t + tile] = sdf.detach()
    return out


@pytest.mark.parametrize("cutoff", [1.5, 3.0, 7.0])
def test_fast_tiled_sdf_equals_general(scene, cutoff):
    m, x, _ = scene
    pr = grid_primitives(m, x, 0.5, None)
    grid = grid_for(100, 150, F64, x.device)
    h, t, s = fast_tiled_sdf(pr, grid, cutoff)
    hg, tg, sg = general_tiled_sdf(_with_grad(pr), grid, cutoff)
    assert sorted((h * grid.n_tiles + t).tolist()) == sorted((hg * grid.n_tiles + tg).tolist())
    # the autograd path takes sqrt(d² + 1e-12) (a finite gradient on a capsule's axis): up to
    # 1e-6 more on the axis itself, ~1e-12 / 2d elsewhere
    torch.testing.assert_close(_dense(h, t, s, pr.M, grid.n_tiles, cutoff),
                               _dense(hg, tg, sg, pr.M, grid.n_tiles, cutoff), rtol=0, atol=1e-6)
    tiles = _dense(h, t, s, pr.M, grid.n_tiles, cutoff).view(pr.M, grid.n_tiles, -1)
    want = dense_sdf(pr, 100, 150).clamp_max(cutoff)  # no autograd: no ε
    torch.testing.assert_close(grid.from_tiles(tiles), want, **TOL[F64])


@pytest.mark.parametrize(("sharpness", "truncation"), [(2.0, 3.0), (0.5, 3.0), (8.0, 2.0)])
def test_fast_energy_equals_general_for_any_chunk(scene, sharpness, truncation):
    m, x, target = scene
    tgt = prepare_target(target, truncation, F64)
    pr = grid_primitives(m, x, 0.5, None)
    want = energy_of_primitives(_with_grad(pr), 2, tgt, sharpness=sharpness).detach()
    for chunk in (None, 1, 5, 64):
        with torch.no_grad():
            got = energy_of_primitives(pr, 2, tgt, sharpness=sharpness, chunk=chunk)
        torch.testing.assert_close(got, want, **TOL[F64])


def test_fast_path_hands_off_the_grid_and_float32():
    m = load_model("two_finger")
    x = synthesize_motion(m, torch.tensor(USERS["r13_35"], dtype=F64), 20,
                          torch.Generator().manual_seed(4))[:, ::5]  # (1, 4, n)
    x = x.clone()
    x[0, 1, 0] += 5000.0  # far right of the grid: no tile reached
    x[0, 3, 1] -= 5000.0
    target = torch.from_numpy(render_masks(m, x[:, :1], 64, 64, seed=2, scale=0.25)[:, 0])
    for dtype, tol in ((F64, TOL[F64]), (torch.float32, {"rtol": 1e-4, "atol": 1e-5})):
        tgt = prepare_target(target, 3.0, dtype)
        pr = grid_primitives(m, x.to(dtype), 0.25, None)
        want = energy_of_primitives(_with_grad(pr), 1, tgt).detach()
        with torch.no_grad():
            got = energy_of_primitives(pr, 1, tgt)
        torch.testing.assert_close(got, want, **tol)
        assert got[0, 1] == got[0, 3] == 1 + 1  # nothing drawn: IoU 0, every target px missed
        far = Primitives(pr.a[1:2], pr.b[1:2], pr.radius[1:2], pr.centre[1:2], pr.gen[1:2],
                         pr.finger)
        h, t, s = fast_tiled_sdf(far, tgt.grid, 3.0)
        assert h.numel() == t.numel() == s.shape[0] == 0


@pytest.mark.slow  # torch.compile takes ~20 s; `python -m pytest -m slow` runs it
@pytest.mark.parametrize("chunk", [None, 1, 5])
def test_compiled_energy_equals_eager(scene, chunk):
    """Groups of every size (chunk 1: one hand, groups of one pair padded to two) and a hand
    off the grid give the eager energies."""
    m, x, target = scene
    x = x.clone()
    x[1, 2, 0] += 5000.0  # no tile reached
    tgt = prepare_target(target, 3.0, F64)
    pr = grid_primitives(m, x, 0.5, None)
    with torch.no_grad():
        want = energy_of_primitives(pr, 2, tgt)
        got = energy_of_primitives(pr, 2, tgt, compiled=True, chunk=chunk)
    torch.testing.assert_close(got, want, **TOL[F64])


@pytest.fixture
def no_compiler(monkeypatch):
    """Compiling fails, as where there is no C++ compiler; nothing has failed before."""
    from torchhand.render import fast

    def broken():
        raise RuntimeError("no compiler here")

    monkeypatch.setattr(fast, "compiled_kernel", broken)
    monkeypatch.setattr(fast, "_BROKEN", [])


def test_compiled_kernel_falls_back_to_eager_with_a_warning(scene, no_compiler):
    """Where compiling fails (no C++ compiler, say), scoring goes on eagerly, warned once."""
    m, x, target = scene
    tgt = prepare_target(target, 3.0, F64)
    pr = grid_primitives(m, x, 0.5, None)
    with torch.no_grad():
        want = energy_of_primitives(pr, 2, tgt)
        with pytest.warns(RuntimeWarning, match="compiled kernel failed"):
            got = energy_of_primitives(pr, 2, tgt, compiled=True)
        again = energy_of_primitives(pr, 2, tgt, compiled=True)  # no second warning
    torch.testing.assert_close(got, want, **TOL[F64])
    torch.testing.assert_close(again, want, **TOL[F64])


def _energy_and_grad(pr: Primitives, tgt, **kw):
    pr = _with_grad(pr)
    e = energy_of_primitives(pr, 2, tgt, **kw)
    w = torch.linspace(0.5, 1.5, e.numel(), dtype=e.dtype).view_as(e)  # distinct weights
    grads = torch.autograd.grad((e * w).sum(), (pr.a, pr.b, pr.radius, pr.centre, pr.gen))
    return e.detach(), grads


@pytest.mark.slow  # compiles the kernel's backward too (~30 s with a cold cache)
@pytest.mark.parametrize("chunk", [None, 5])
def test_compiled_energy_gradient_equals_autograd(scene, chunk):
    """With a gradient, the compiled kernel's energies and its compiled backward equal the
    autograd path's (float64), a hand off the grid included."""
    m, x, target = scene
    x = x.clone()
    x[1, 2, 0] += 5000.0
    tgt = prepare_target(target, 3.0, F64)
    pr = grid_primitives(m, x, 0.5, None)
    e0, g0 = _energy_and_grad(pr, tgt, analytic=False)
    e1, g1 = _energy_and_grad(pr, tgt, compiled=True, chunk=chunk)
    torch.testing.assert_close(e1, e0, **TOL[F64])
    assert max(float(g.abs().amax()) for g in g0) > 1e-3  # the energy has a slope here
    for a, b in zip(g1, g0):
        # the autograd path takes sqrt(d² + 1e-12) (a finite gradient on a capsule's axis)
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-8)


def test_compiled_gradient_falls_back_to_autograd_with_a_warning(scene, no_compiler):
    m, x, target = scene
    tgt = prepare_target(target, 3.0, F64)
    pr = grid_primitives(m, x, 0.5, None)
    e0, g0 = _energy_and_grad(pr, tgt)
    with pytest.warns(RuntimeWarning, match="compiled kernel failed"):
        e1, g1 = _energy_and_grad(pr, tgt, compiled=True)
    torch.testing.assert_close(e1, e0, **TOL[F64])
    for a, b in zip(g1, g0):
        torch.testing.assert_close(a, b, **TOL[F64])


@pytest.mark.parametrize(("sharpness", "truncation", "chunk"),
                         [(2.0, 3.0, None), (0.5, 3.0, 5), (8.0, 2.0, 1)])
def test_analytic_gradient_equals_autograd(scene, sharpness, truncation, chunk):
    """The default gradient (fast path forward, hand-written backward) equals autograd through
    the general rasteriser (float64): both targets, a grid that is not whole tiles, a hand off
    the grid, the palm facing the camera, any chunking."""
    m, x, target = scene
    x = x.clone()
    x[1, 2, 0] += 5000.0  # reaches no tile: no gradient, no error
    L = m.layout
    x[0, 3, L.q] = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=F64)  # thickness edge end-on
    tgt = prepare_target(target, truncation, F64)
    pr = grid_primitives(m, x, 0.5, None)
    kw = dict(sharpness=sharpness)
    e0, g0 = _energy_and_grad(pr, tgt, analytic=False, **kw)
    e1, g1 = _energy_and_grad(pr, tgt, chunk=chunk, **kw)
    torch.testing.assert_close(e1, e0, **TOL[F64])
    assert min(float(g.abs().amax()) for g in g0) > 1e-3  # every kind of part has a slope
    for a, b in zip(g1, g0):
        # the autograd path's union is sqrt(d² + 1e-12) (a finite gradient on an axis)
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-8)
    assert all(float(g[8].abs().amax()) == 0 for g in g1[:2])  # the hand off the grid (1, 2)


def test_analytic_gradient_float32_and_nothing_reached(scene):
    """float32 runs the same backward (close to float64's); hands that reach no tile at all
    get zero gradients."""
    m, x, target = scene
    pr = grid_primitives(m, x, 0.5, None)
    e64, g64 = _energy_and_grad(pr, prepare_target(target, 3.0, F64))
    pr32 = Primitives(*(t.float() for t in (pr.a, pr.b, pr.radius, pr.centre, pr.gen)),
                      pr.finger)
    e32, g32 = _energy_and_grad(pr32, prepare_target(target, 3.0, torch.float32))
    torch.testing.assert_close(e32.double(), e64, rtol=1e-4, atol=1e-5)
    for a, b in zip(g32, g64):
        torch.testing.assert_close(a.double(), b, rtol=1e-3, atol=1e-3 * float(b.abs().amax()))
    far = grid_primitives(m, x + torch.tensor([9000.0] + [0.0] * (m.n - 1), dtype=F64), 0.5,
                          None)
    e, g = _energy_and_grad(far, prepare_target(target, 3.0, F64))
    assert torch.isfinite(e).all()
    assert all(float(v.abs().amax()) == 0 for v in g)


def test_analytic_gradient_of_exactly_tied_parts_is_not_doubled(scene):
    """Two capsules that coincide tie at every pixel: the pixel's gradient goes to one of them
    (autograd splits it), so their sum equals autograd's and is not counted twice."""
    m, x, target = scene
    pr = grid_primitives(m, x, 0.5, None)
    a, b, r = pr.a.clone(), pr.b.clone(), pr.radius.clone()
    i, j = pr.S - 1, pr.S - 2  # a fingertip's link, and its copy
    a[:, j], b[:, j], r[:, j] = a[:, i], b[:, i], r[:, i]
    pr = Primitives(a, b, r, pr.centre, pr.gen, pr.finger)
    tgt = prepare_target(target, 3.0, F64)
    e0, g0 = _energy_and_grad(pr, tgt, analytic=False)
    e1, g1 = _energy_and_grad(pr, tgt)
    torch.testing.assert_close(e1, e0, **TOL[F64])
    rest = [k for k in range(pr.S) if k not in (i, j)]
    for got, want in zip(g1[:3], g0[:3]):
        assert float((want[:, i] + want[:, j]).abs().amax()) > 1e-3
        # autograd splits evenly where the copies' distances are equal to the bit; on some
        # CPUs some pixels' are not (the copy sits in another lane of a vectorised loop), and
        # there it gives one copy all. Either way the sum is what is compared.
        torch.testing.assert_close(got[:, i] + got[:, j], want[:, i] + want[:, j], rtol=1e-6,
                                   atol=1e-8)
        torch.testing.assert_close(got[:, rest], want[:, rest], rtol=1e-6, atol=1e-8)


def test_union_winner_names_the_part_whose_value_it_took(scene):
    """``_union(..., winner=True)``: at every pixel the union equals the value of the part the
    winner map names (the palm's slab distance, or that capsule triple's distance, computed
    here again from the part tables), no part named is farther than the union, and ties go to
    the palm before a capsule."""
    from torchhand.render.fast import _pairs, _part_tables, _union
    from torchhand.render.soft import TILE

    m, x, _ = scene
    pr = grid_primitives(m, x, 0.5, None)
    grid = grid_for(100, 150, F64, x.device)
    Fc, hr, Fp, ph = _part_tables(pr)
    pairs = _pairs(pr, grid, 7.0 + grid.half_diagonal, Fc, hr, Fp, ph)
    hand, tile, Kp, _, tri_hp, tri_tile, tri_row = pairs
    sdf, win = _union(grid, Fc, hr, Fp, ph, pairs, winner=True)
    torch.testing.assert_close(sdf, _union(grid, Fc, hr, Fp, ph, pairs), rtol=0, atol=0)
    # every part's value at every pixel of its pair, from the frames (1, x, y)
    px = torch.stack([torch.ones_like(grid.basis[1]), grid.basis[1], grid.basis[2]]).to(F64)
    corner = torch.stack([grid.tx, grid.ty], -1).to(F64)

    def at(F, tiles):  # F (R, k, 3) rows over pixels (1, x, y) of tiles (R,)
        c = corner[tiles]
        return F[..., 0:1] + F[..., 1:2] * (c[:, None, 0:1] + px[1]) \
            + F[..., 2:3] * (c[:, None, 1:2] + px[2])

    palm = (at(Fp[hand[:Kp]], tile[:Kp]).abs() - ph[hand[:Kp]][..., None]).amax(1)  # (Kp, T²)
    sw = at(Fc.view(-1, 2, 3)[tri_hp], tri_tile)  # (Q, 2, T²)
    half, rad = hr.view(-1, 2)[tri_hp].unbind(-1)
    e = (sw[:, 0].abs() - half[:, None]).clamp_min(0)
    cap = (e * e + sw[:, 1] ** 2).sqrt() - rad[:, None]  # (Q, T²)
    named = torch.where(win >= 0, cap[win.clamp_min(0).long(), torch.arange(TILE * TILE)],
                        torch.cat([palm, sdf.new_full((len(sdf) - Kp, TILE * TILE), 1e9)]))
    torch.testing.assert_close(named, sdf, rtol=0, atol=1e-9)
    assert bool((win[Kp:] >= 0).all())  # pairs the palm does not reach
    assert bool((tri_row[win[win >= 0].long()] == (win >= 0).nonzero()[:, 0]).all())
    # the palm where it ties the best capsule, or is below it
    best_cap = torch.full_like(sdf, float("inf")).scatter_reduce_(
        0, tri_row[:, None].expand_as(cap), cap, "amin")
    assert bool(((win[:Kp] == -1) == (palm <= best_cap[:Kp] + 1e-12)).all())
