"""The coarse stage's rule that kept candidates differ (``CoarseConfig.distinct_deg``)."""

from __future__ import annotations

import math

import torch

from torchhand.coarse.search import distinct_top


def _greedy_reference(x, score, K, radius, cols):
    """One sequence, plain Python: the best valid unpicked candidate at least ``radius``
    from every pick, else the best unpicked."""
    N = len(score)
    picked = []
    for _ in range(min(K, N)):
        rest = [i for i in range(N) if i not in picked]
        far = [i for i in rest if math.isfinite(float(score[i]))
               and all(max(abs(math.remainder(float(x[i, c] - x[j, c]), 2 * math.pi))
                           for c in cols) >= radius for j in picked)]
        pool = far or rest  # no valid distinct one left: fill by score
        picked.append(max(pool, key=lambda i: float(score[i])))
    return sorted(picked, key=lambda i: (-float(score[i]), i))


def test_distinct_top_equals_a_plain_greedy_reference_batched():
    g = torch.Generator().manual_seed(3)
    B, N, n, K = 6, 40, 7, 8
    x = torch.randn(B, N, n, generator=g, dtype=torch.float64) * 0.2
    x[:, ::3] = x[:, :1]  # clusters of copies, so the rule has work to do
    x[:, ::3, 3:] += 0.01 * torch.randn(B, (N + 2) // 3, n - 3, generator=g,
                                        dtype=torch.float64)
    score = torch.randn(B, N, generator=g, dtype=torch.float64)
    score[0, 5:] = -math.inf  # invalid candidates: fill only after the valid ones
    cols = torch.tensor([3, 4, 5, 6])
    radius = math.radians(8.0)
    got = distinct_top(x, score, K, radius, cols)
    for b in range(B):
        assert got[b].tolist() == _greedy_reference(x[b], score[b], K, radius, cols.tolist())
    # one at a time equals batched
    for b in range(B):
        assert torch.equal(distinct_top(x[b:b + 1], score[b:b + 1], K, radius, cols)[0], got[b])


def test_distinct_top_skips_near_copies_and_fills_with_them_last():
    # three candidates: a, a copy 1° off on one joint (second best), one 20° off (worst)
    x = torch.zeros(1, 3, 4, dtype=torch.float64)
    x[0, 1, 2] = math.radians(1.0)
    x[0, 2, 3] = math.radians(20.0)
    score = torch.tensor([[3.0, 2.0, 1.0]], dtype=torch.float64)
    cols = torch.tensor([2, 3])
    assert distinct_top(x, score, 2, math.radians(5.0), cols).tolist() == [[0, 2]]
    assert distinct_top(x, score, 3, math.radians(5.0), cols).tolist() == [[0, 1, 2]]
    # radius 0: plain top-k by score
    assert distinct_top(x, score, 2, 0.0, cols).tolist() == [[0, 1]]
    # angles wrap: 359° from 0° is 1° away, a near copy
    x[0, 2, 3] = math.radians(359.0)
    assert distinct_top(x, score, 2, math.radians(5.0), cols).tolist() == [[0, 1]]
