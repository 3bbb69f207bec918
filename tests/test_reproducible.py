"""A sequence's numbers do not depend on its batch: the filter's products off BLAS
(core.linalg.matvec) and MKL's opt-in strict mode (core.reproducible)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch

from torchhand.core.linalg import matvec
from torchhand.core.reproducible import mkl_reproducibility
from torchhand.filter.ekf import _update_whitened


def _in_fresh_process(code: str, **env) -> str:
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env={**{k: v for k, v in os.environ.items()
                                              if k != "MKL_CBWR"}, **env})
    assert run.returncode == 0, run.stderr
    return run.stdout.strip().splitlines()[-1]


@pytest.mark.skipif(mkl_reproducibility() == "no mkl", reason="torch without MKL")
def test_strict_mode_is_opt_in_and_only_before_the_first_computation():
    ask = "import torchhand\nprint(torchhand.mkl_reproducibility())"
    assert _in_fresh_process(ask) == "default"
    assert _in_fresh_process(ask, MKL_CBWR="AUTO,STRICT") == "strict"
    assert _in_fresh_process("import torchhand\nprint(torchhand.enable_strict_mkl(), "
                             "torchhand.mkl_reproducibility())") == "True strict"
    assert _in_fresh_process("import torch, torchhand\ntorch.randn(8, 8) @ torch.randn(8, 8)\n"
                             "print(torchhand.enable_strict_mkl(), "
                             "torchhand.mkl_reproducibility())") == "False default"


def test_matvec_is_the_product_and_rounds_a_row_the_same_anywhere():
    g = torch.Generator().manual_seed(0)
    A = torch.randn(40, 31, 78, generator=g, dtype=torch.float64)
    v = torch.randn(40, 78, generator=g, dtype=torch.float64)
    torch.testing.assert_close(matvec(A, v), (A @ v[..., None])[..., 0], rtol=0, atol=1e-12)
    A32, v32 = A.float(), v.float()
    whole = matvec(A32, v32)
    for s in range(1, 9):  # the same rows, copied to other places (other alignments)
        assert torch.equal(matvec(A32[s:s + 7].clone(), v32[s:s + 7].clone()), whole[s:s + 7])


def test_the_outline_updates_inner_step_rounds_a_belief_the_same_anywhere():
    """The iterated update's inner step (mean alone) for float32 beliefs copied to other
    places in their batch: the same bits (MKL's upper triangular solve of Lmᵀ did not give
    them). In float64 MKL's batched matrix products themselves round by alignment (~1e-16
    here), which the float64 batched-equals-alone tests allow for."""
    dtype = torch.float32
    g = torch.Generator().manual_seed(1)
    B, n, m = 24, 31, 78
    A = torch.randn(B, n, n, generator=g, dtype=dtype)
    cov = A @ A.mT / n + 0.1 * torch.eye(n, dtype=dtype)
    mean = torch.randn(B, n, generator=g, dtype=dtype)
    H = torch.randn(B, m, n, generator=g, dtype=dtype)
    y_hat = torch.randn(B, m, generator=g, dtype=dtype)
    R = 0.5 + torch.rand(B, m, generator=g, dtype=dtype)
    mask = torch.rand(B, m, generator=g) < 0.8
    whole, _, _ = _update_whitened(mean, cov, y_hat, H, R, mask, need_cov=False)
    full, _, _ = _update_whitened(mean, cov, y_hat, H, R, mask, need_cov=True)
    torch.testing.assert_close(whole, full, rtol=0, atol=1e-4)
    for s in (1, 3, 5, 7):
        rows = slice(s, s + 9)
        part, _, _ = _update_whitened(*(t[rows].clone() for t in (mean, cov, y_hat, H, R, mask)),
                                      need_cov=False)
        assert torch.equal(part, whole[rows])


def test_on_whole_blocks_gives_an_element_the_same_bits_in_any_tensor():
    """A float32 atan2 (sin, cos) rounds an element differently in the vectorised body, the
    scalar tail and on a strided input; padded to whole blocks and made contiguous it does
    not, whatever tensor the element comes in, and it is the function's value."""
    from torchhand.core.linalg import on_whole_blocks

    g = torch.Generator().manual_seed(2)
    y = torch.randn(4096, generator=g)
    x = torch.randn(4096, generator=g)
    whole = on_whole_blocks(torch.atan2, y, x)
    torch.testing.assert_close(whole, torch.atan2(y.double(), x.double()).float(), rtol=0,
                               atol=1e-6)
    for n in (1, 16, 48, 64, 96, 1000):
        for s in (0, 16, 40):
            part = on_whole_blocks(torch.atan2, y[s:s + n].clone(), x[s:s + n].clone())
            assert torch.equal(part, whole[s:s + n])
    pairs = torch.stack([y, x], -1)  # the inputs as strided views, as d[..., 1] and d[..., 0]
    assert torch.equal(on_whole_blocks(torch.atan2, pairs[:64, 0], pairs[:64, 1]), whole[:64])
    s, c = on_whole_blocks(lambda a: (torch.sin(a), torch.cos(a)), y.view(64, 64)[3:9])
    assert s.shape == (6, 64) and torch.equal(s.reshape(-1), on_whole_blocks(torch.sin, y)[192:576])
    assert torch.equal(c.reshape(-1), on_whole_blocks(torch.cos, y)[192:576])
