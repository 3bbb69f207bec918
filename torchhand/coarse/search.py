"""Coarse matching (digest §2): score candidate silhouettes against the input, keep the best.

Candidates are scored by the soft-silhouette energy ``E`` of :mod:`torchhand.render.score` on a
coarse raster (``grid_scale`` of the image), as a log-likelihood ``-E / temperature`` plus the
candidate's log prior. The search runs in prior order and in stages: a sequence whose best
energy is already below ``good_energy`` after a stage stops there (most tracked frames need
only the first stage), the others go on with the next, less probable candidates. The ``keep``
best that differ from each other (``distinct_deg``) become the coarse hypotheses; a few
gradient steps of the differentiable energy refine them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as Fn
from torch import Tensor

from ..core import check_config_numbers, wrap_angle
from ..model.hand import HandModel
from ..render.score import Target, prepare_target, silhouette_energy
from .candidates import normal_draws, pose_index, project_to_constraints

__all__ = ["CoarseConfig", "CoarseResult", "CoarseMatcher", "distinct_top", "joint_distance",
           "downsample_masks"]


@dataclass(frozen=True)
class CoarseConfig:
    """Settings of the coarse stage. Pixels are image pixels unless said otherwise."""

    candidates: int = 64
    """candidates per sequence and tracked frame, in prior order."""
    init_candidates: int = 4096
    """candidates per sequence for the first frame (no prediction yet)."""
    keep: int = 16
    """candidates the search keeps per sequence, the refinement's starts (the tracker keeps
    ``PipelineConfig.kept_candidates`` of the refined and their starts). 16 instead of 8 with
    32 kept after the refinement: candidate recall 0.921 -> 0.933 in the silhouette experiment
    (16 seeds per user)."""
    stages: int = 3
    """the prior-ordered search evaluates its candidates in this many chunks."""
    good_energy: float = 0.12
    """a sequence stops searching once its best energy is below this."""
    grid_scale: float = 0.25
    """coarse raster pixels per image pixel (240×320 -> 60×80)."""
    sharpness: float = 5.0
    """of the soft mask, per grid pixel."""
    truncation: float = 3.0
    """grid pixels where the distance terms of the energy saturate."""
    temperature: float = 0.02
    """energy -> log-likelihood: ``-E / temperature``."""
    spread: float = 1.5
    """the prediction's std is widened by this for the search."""
    min_translation_std: float = 3.0
    min_angle_std_deg: float = 10.0
    min_quat_std: float = 0.02
    refine_steps: int = 96
    """the first frame's gradient steps on the kept candidates (0: none; tracked frames have
    ``PipelineConfig.track_refine_steps``). Once per sequence, so cheap: in the silhouette
    experiment (100 seeds per user) 32 instead of 6 took the first frame's candidate recall
    from 0.15 to 0.41, the whole run's from 0.718 to 0.731 and its joint RMSE from 6.43 to
    6.20°, in the same wall time within noise (647 against 646 s). With 32 candidates kept,
    96 instead of 32 took the first frame's recall from 0.44 to 0.66 (40 seeds per user,
    0.7 s more per sequence at 1 thread; 192: 0.66). More starts, rounds and candidates of
    the first frame's search (8, 3, 8,192) gave 0.55 alone, and beside the 96 0.71 on the
    first frame but nothing over the run (16 seeds per user: 0.948 against 0.953); steps
    shrinking over the refinement did worse (0.55: the full steps explore)."""
    refine_lr_px: float = 1.0
    refine_lr_deg: float = 2.0
    refine_lr_quat: float = 0.01
    refine_best_iterate: bool = True
    """each refined candidate ends at the best iterate it visited rather than at the last:
    Adam's constant steps explore, but they jitter about a minimum by up to a step. It costs
    one more energy evaluation per refinement; 32 seeds of the larger user: candidate recall
    0.955 -> 0.961, joint RMSE 5.06 -> 4.57°, median r13 error 1.58 -> 0.90 px, in no more
    wall time."""
    distinct_deg: float = 5.0
    """kept candidates differ by at least this on some joint angle (0: no such rule): a
    candidate nearer than that to a better kept one gives its place to the next best, and a
    refinement that would take it there is not kept. The energy of a silhouette is flat along
    some joints (flexion seen in depth), so near-copies of one fit say less about where the
    hand is than fits spread along the flat valley. In the silhouette experiment it is what
    lets ``PipelineConfig.track_carry`` pay (50 seeds per user: recall 0.710 -> 0.717 alone,
    0.733 with it; a kept candidate's nearest other 9.2° away, median, 4.2° with carrying
    alone, 6.6° with both)."""
    compiled: bool = False
    """rank candidates with the fused ``torch.compile`` kernel of
    :mod:`torchhand.render.fast` (~2.3× the eager rate at 64²; compiling costs seconds once per
    process and needs a C++ compiler; it falls back to eager, with a warning, where compiling
    fails)."""

    def __post_init__(self):
        check_config_numbers(self, skip=("compiled", "refine_best_iterate"))
        for name in ("compiled", "refine_best_iterate"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"CoarseConfig.{name}: expected true or false, got "
                                 f"{getattr(self, name)!r}")
        for name in ("candidates", "init_candidates", "keep", "stages"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"CoarseConfig.{name}: expected an int >= 1, got "
                                 f"{getattr(self, name)!r}")
        if self.keep > self.candidates:
            raise ValueError(f"CoarseConfig.keep ({self.keep}) must not exceed candidates "
                             f"({self.candidates})")
        if not 0 < self.grid_scale <= 1:
            raise ValueError(f"CoarseConfig.grid_scale: expected in (0, 1], got "
                             f"{self.grid_scale!r}")


@dataclass
class CoarseResult:
    """The kept candidates of B sequences, best first."""

    x: Tensor  # (B, K, n)
    log_score: Tensor  # (B, K) log-likelihood + log prior
    energy: Tensor  # (B, K) silhouette energy
    evaluated: Tensor  # (B,) candidates scored per sequence

    def take(self, order: Tensor) -> "CoarseResult":
        """The candidates ``order`` (B, K) of every sequence, in that order."""
        n = self.x.shape[-1]
        return CoarseResult(self.x.gather(1, order[..., None].expand(-1, -1, n)),
                            self.log_score.gather(1, order), self.energy.gather(1, order),
                            self.evaluated)

    def first(self, K: int) -> "CoarseResult":
        """The first K candidates of every sequence (the best, where sorted). Where there are
        fewer, copies of the last one fill the rest, with score -inf and energy inf so that
        they are never preferred: a copy adds nothing, it keeps every frame the same width."""
        short = K - self.x.shape[1]
        if short <= 0:
            return CoarseResult(self.x[:, :K], self.log_score[:, :K], self.energy[:, :K],
                                self.evaluated)

        def fill(v: Tensor, value: float | None = None) -> Tensor:
            last = v[:, -1:].expand(v.shape[0], short, *v.shape[2:])
            return torch.cat([v, last if value is None else torch.full_like(last, value)], 1)

        return CoarseResult(fill(self.x), fill(self.log_score, -math.inf),
                            fill(self.energy, math.inf), self.evaluated)


def downsample_masks(masks: Tensor, scale: float) -> Tensor:
    """(B, H, W) masks -> (B, h, w) float masks on the coarse grid (block average > 0.5).

    ``1 / scale`` must be an integer (the block side); pixel centres follow ``cv2.resize``.
    """
    f = round(1.0 / scale)
    if abs(f * scale - 1.0) > 1e-9:
        raise ValueError(f"grid_scale: 1 / grid_scale must be an integer, got {scale!r}")
    m = (masks != 0).float() if not masks.is_floating_point() else (masks > 0.5).float()
    if f == 1:
        return m
    H, W = m.shape[-2:]
    m = Fn.pad(m, (0, (-W) % f, 0, (-H) % f))
    return (Fn.avg_pool2d(m[:, None], f)[:, 0] > 0.5).float()


def joint_distance(a: Tensor, b: Tensor, cols: Tensor | slice) -> Tensor:
    """max |Δθ| (rad, wrapped) over joint entries ``cols`` of (..., n) states (a slice of
    them: no copy)."""
    return wrap_angle(a[..., cols] - b[..., cols]).abs().amax(-1)


def distinct_top(x: Tensor, score: Tensor, K: int, radius: float, cols: Tensor) -> Tensor:
    """(B, K) indices of the K best of ``x`` (B, N, n) by ``score`` (B, N), greedily skipping
    any within ``radius`` (max |Δθ| over ``cols``, rad) of one already picked; where fewer
    than K valid ones are that far apart, the best of the skipped fill the rest. Best first
    (ties by index), as ``topk``."""
    B, N, _ = x.shape
    K = min(K, N)
    if radius <= 0:
        return score.topk(K, dim=1).indices
    ar = torch.arange(B, device=x.device)
    rank = torch.empty_like(score, dtype=torch.long)  # 0: the best (ties by index)
    rank.scatter_(1, score.argsort(dim=1, descending=True, stable=True),
                  torch.arange(N, device=x.device).expand(B, N))
    free = score.clone()  # -inf: picked, near a pick, or invalid
    taken = torch.zeros(B, N, dtype=torch.bool, device=x.device)
    picks = []
    xj = x[..., cols]  # (B, N, J) the joints, gathered once
    for _ in range(K):  # K picks, each over all B sequences and N candidates at once
        exhausted = torch.isneginf(free).all(1)
        i = torch.where(exhausted, rank.masked_fill(taken, N).argmin(1), free.argmax(1))
        picks.append(i)
        taken[ar, i] = True
        near = joint_distance(xj, xj[ar, i][:, None], slice(None)) < radius  # (B, N)
        free = free.masked_fill(near | taken, -math.inf)
    idx = torch.stack(picks, 1)
    return idx.gather(1, rank.gather(1, idx).argsort(dim=1))


class CoarseMatcher:
    """Scores and keeps candidate poses of one model against coarse masks."""

    def __init__(self, model: HandModel, config: CoarseConfig = CoarseConfig()):
        self.model, self.config = model, config
        L = model.layout
        idx = pose_index(model)
        std = torch.empty(idx.numel(), dtype=torch.float64)
        std[: L.t.stop - L.t.start] = config.min_translation_std
        std[2:6] = config.min_quat_std
        std[6:] = math.radians(config.min_angle_std_deg)
        self.min_std = std
        self._joints = torch.arange(L.theta.start, L.theta.stop)

    def target(self, masks: Tensor, dtype=torch.float32) -> Target:
        """The coarse-grid target of (B, H, W) masks (once per frame)."""
        c = self.config
        return prepare_target(downsample_masks(masks, c.grid_scale), c.truncation, dtype)

    def energy(self, x: Tensor, target: Target) -> Tensor:
        """(B, N, n) -> (B, N) energies (differentiable)."""
        c = self.config
        return silhouette_energy(self.model, x, target, sharpness=c.sharpness,
                                 scale=c.grid_scale, compiled=c.compiled)

    def select(self, x: Tensor, log_prior: Tensor, target: Target, keep: int | None = None
               ) -> CoarseResult:
        """Score ``x`` (B, N, n) in prior order, stage by stage; keep the best.

        Args:
            log_prior: (B, N) log prior of each candidate (x is in descending prior order).
        """
        c = self.config
        K = keep or c.keep
        B, N, n = x.shape
        dev = x.device
        stages = max(1, min(c.stages, N // max(K, 1)))
        bounds = [round(N * s / stages) for s in range(stages + 1)]
        evaluated = torch.zeros(B, dtype=torch.long, device=dev)
        todo = torch.arange(B, device=dev)
        kept_x = x.new_zeros(B, K, n)
        kept_s = x.new_full((B, K), -math.inf)
        kept_e = x.new_full((B, K), math.inf)
        for s in range(stages):
            lo, hi = bounds[s], bounds[s + 1]
            if todo.numel() == 0 or hi <= lo:
                break
            xs = x[todo, lo:hi]
            sub = subset_target(target, todo)
            with torch.no_grad():
                e = self.energy(xs, sub)  # (b, hi - lo)
            score = -e / c.temperature + log_prior[todo, lo:hi]
            evaluated[todo] += hi - lo
            cand_x = torch.cat([kept_x[todo], xs], 1)
            cand_s = torch.cat([kept_s[todo], score], 1)
            cand_e = torch.cat([kept_e[todo], e], 1)
            top = distinct_top(cand_x, cand_s, K, math.radians(c.distinct_deg),
                               self._joints.to(dev))
            kept_x[todo] = cand_x.gather(1, top[..., None].expand(-1, -1, n))
            kept_s[todo] = cand_s.gather(1, top)
            kept_e[todo] = cand_e.gather(1, top)
            todo = todo[kept_e[todo].amin(1) > c.good_energy]
        return CoarseResult(kept_x, kept_s, kept_e, evaluated)

    def refine(self, res: CoarseResult, target: Target, log_prior_fn=None,
               steps: int | None = None, keep: int | None = None, halvings: int = 0
               ) -> CoarseResult:
        """A few gradient steps of the energy on the kept candidates' pose (t, q, θ), in
        units where one step moves about ``refine_lr_*``; each candidate keeps its refinement
        where that raised its score, and they are re-sorted. With ``distinct_deg`` the K best
        of the refined and their starts that differ by that much are kept instead (two
        candidates that slid into one minimum leave room for a start elsewhere).

        Args:
            log_prior_fn: maps (B, K, n) states to (B, K) log prior (differentiable) or None.
            steps: Adam steps (None: ``config.refine_steps``). Adam moves each coordinate
                about one unit per step whatever the slope, so a candidate ``k`` units off
                needs at least ``k`` steps.
            keep: candidates returned, the best (None: as many as ``res`` has). With
                ``distinct_deg`` they come from the refined and their starts, so up to twice
                as many as ``res`` has; otherwise up to as many.
            halvings: successive halving, this many times at equal shares of the steps
                (at most once per step: cuts that round to the same step, or to the first,
                are one or none): the worse half of each sequence's candidates still
                stepping (by the lowest objective each has reached) stop there and keep
                their best iterate (needs ``refine_best_iterate``). 0: every candidate takes
                every step.

        Returns:
            (B, keep) candidates, best first (fewer where the pool has fewer).
        """
        c = self.config
        steps = c.refine_steps if steps is None else steps
        K = res.x.shape[1] if keep is None else keep
        if steps == 0:
            K = min(K, res.x.shape[1])
            if K == res.x.shape[1]:
                return res
            return res.take(distinct_top(res.x, res.log_score, K,
                                         math.radians(c.distinct_deg),
                                         self._joints.to(res.x.device)))
        if isinstance(halvings, bool) or not isinstance(halvings, int) or halvings < 0:
            raise ValueError(f"refine: halvings: expected an int >= 0, got {halvings!r}")
        if halvings and not c.refine_best_iterate:
            raise ValueError("refine: halvings need CoarseConfig.refine_best_iterate (a "
                             "candidate that stops keeps its best iterate)")
        idx = pose_index(self.model).to(res.x.device)
        unit = torch.empty(idx.numel(), dtype=res.x.dtype, device=res.x.device)
        unit[:2], unit[2:6] = c.refine_lr_px, c.refine_lr_quat
        unit[6:] = math.radians(c.refine_lr_deg)
        x0 = res.x.detach()
        u = torch.zeros(x0.shape[:-1] + (idx.numel(),), dtype=x0.dtype, device=x0.device,
                        requires_grad=True)
        # eps: a slope under 0.01 per unit step is none (Adam would take a whole step on its
        # sign, so round-off in a flat direction would move the candidate)
        opt = torch.optim.Adam([u], lr=1.0, eps=1e-2)
        valid = torch.isfinite(res.log_score)

        def states(u):
            x = x0.clone()
            x[..., idx] = x0[..., idx] + u * unit
            return x

        def objective(x):
            obj = self.energy(x, target) / c.temperature
            return obj - log_prior_fn(x) if log_prior_fn is not None else obj

        # Adam's full-size steps explore, but its last iterate jitters about a minimum by up
        # to a step: each candidate ends at the best iterate it visited
        best_obj = torch.full(valid.shape, math.inf, dtype=x0.dtype, device=x0.device)
        best_u = torch.zeros_like(u, requires_grad=False)
        # successive halving: at these steps the worse half of the stepping candidates stop
        # (each keeps its best iterate), so the later steps go to those likelier to be kept
        cuts = {round(steps * (r + 1) / (halvings + 1)) for r in range(halvings)} - {0}
        B, N = valid.shape
        act = torch.arange(N, device=x0.device).expand(B, N)  # (B, A) those still stepping

        def rows(v: Tensor) -> Tensor:  # v (B, N, ...) -> the stepping ones' (B, A, ...)
            return v.gather(1, act.view(B, -1, *([1] * (v.dim() - 2))).expand(
                -1, -1, *v.shape[2:]))

        def keep_better(obj: Tensor) -> None:  # obj (B, A): the stepping ones' best so far
            nonlocal best_obj, best_u
            was = rows(best_obj)
            better = obj < was
            best_obj = best_obj.scatter(1, act, torch.where(better, obj, was))
            best_u = best_u.scatter(1, act[..., None].expand(-1, -1, u.shape[-1]),
                                    torch.where(better[..., None], rows(u), rows(best_u)))

        for i in range(steps):
            if i in cuts:
                with torch.no_grad():
                    bo = torch.where(rows(valid), rows(best_obj), math.inf)
                    act = act.gather(1, bo.argsort(dim=1, stable=True)[
                        :, : (act.shape[1] + 1) // 2])
            opt.zero_grad()
            obj = objective(rows(states(u)))
            if c.refine_best_iterate:
                with torch.no_grad():
                    keep_better(obj)
            torch.where(rows(valid), obj, 0.0).sum().backward()
            opt.step()
        with torch.no_grad():
            if c.refine_best_iterate:  # the last iterate, then each at its best
                keep_better(objective(rows(states(u))))
                u = best_u
            x = project_to_constraints(self.model, states(u))
            e = self.energy(x, target)
            lp = log_prior_fn(x) if log_prior_fn is not None else 0.0
            s = torch.where(valid, -e / c.temperature + lp, -math.inf)
            if c.distinct_deg > 0:  # the best distinct of the refined and their starts
                pool = CoarseResult(torch.cat([x, res.x], 1), torch.cat([s, res.log_score], 1),
                                    torch.cat([e, res.energy], 1), res.evaluated)
                return pool.take(distinct_top(pool.x, pool.log_score, K,
                                              math.radians(c.distinct_deg),
                                              self._joints.to(x.device)))
            # keep a refinement only where it helped
            better = s > res.log_score
            x = torch.where(better[..., None], x, res.x)
            s = torch.where(better, s, res.log_score)
            e = torch.where(better, e, res.energy)
            return CoarseResult(x, s, e, res.evaluated).take(
                s.argsort(1, descending=True)[:, :K])


def merge(a: CoarseResult, b: CoarseResult) -> CoarseResult:
    """The candidates of both results (unsorted: a's, then b's)."""
    return CoarseResult(torch.cat([a.x, b.x], 1), torch.cat([a.log_score, b.log_score], 1),
                        torch.cat([a.energy, b.energy], 1), a.evaluated + b.evaluated)


def finger_blocks(model: HandModel) -> list[Tensor]:
    """Per finger, the state entries of its joint angles."""
    L = model.layout
    out = []
    for f in model.spec.fingers:
        out.append(torch.tensor([L.index(j.name) for j in f.joints]))
    return out


def block_search(matcher: CoarseMatcher, start: Tensor, target: Target, draws: int,
                 generator: torch.Generator, rounds: int = 2, std: Tensor | None = None,
                 pose_std: Tensor | None = None,
                 proposals: tuple[Tensor, Tensor] | None = None) -> CoarseResult:
    """Coordinate search over fingers: each finger's joints are redrawn (uniformly inside
    their limits, ``draws`` per start) with the rest of the pose fixed, and the best kept; the
    silhouette energy nearly separates over fingers, so this finds what joint draws over all
    fingers at once would need exponentially many candidates for.

    Args:
        start: (B, S, n) starting poses (e.g. the best of a first, global search).
        draws: random draws per block and start (0: only the ``proposals``).
        std: (B, J) per-joint std (rad) to draw around the current pose (prior order), or
            None to draw uniformly inside the limits.
        pose_std: (B, 6) std of the palm's (t, q) draws around the current pose, a block of
            its own searched before the fingers in every round; None: the palm stays.
        proposals: ``(theta (B, S, F, M, J_f), valid (B, S, F, M))`` extra joint draws per
            finger block (:class:`~torchhand.coarse.proposals.FingerProposals`), tried in
            every round beside the random ones; invalid ones are skipped.

    Returns:
        The S improved starts, best first.
    """
    model = matcher.model
    B, S, n = start.shape
    lo, hi = (v.to(start) for v in model.joint_limits())
    th0 = model.layout.theta.start
    x = start.clone()
    with torch.no_grad():
        e_best = matcher.energy(x, target)  # (B, S)
    L = model.layout
    palm_cols = torch.arange(L.t.start, L.q.stop, device=start.device)
    evaluated = [0]

    def keep_best(cand: Tensor) -> None:  # cand (B, S, D, n): each start keeps its best draw
        nonlocal x, e_best
        D = cand.shape[2]
        with torch.no_grad():
            e = matcher.energy(cand.reshape(B, S * D, n), target).reshape(B, S, D)
        e_min, arg = e.min(-1)
        better = e_min < e_best
        pick = cand.gather(2, arg[..., None, None].expand(B, S, 1, n))[:, :, 0]
        evaluated[0] += S * D
        x = torch.where(better[..., None], pick, x)
        e_best = torch.where(better, e_min, e_best)

    for _ in range(rounds):
        if pose_std is not None and draws:
            z = normal_draws(draws, 6, generator, torch.float64).to(start)
            cand = x[:, :, None].expand(B, S, draws, n).clone()
            cand[..., palm_cols] = x[:, :, None, palm_cols] + z * pose_std[:, None, None]
            keep_best(cand)
        for f, cols in enumerate(finger_blocks(model)):
            cols = cols.to(start.device)
            j = cols - th0
            cand = x.new_zeros(B, S, 0, n)
            if draws:
                z = normal_draws(draws, len(cols), generator, torch.float64).to(start)
                cand = x[:, :, None].expand(B, S, draws, n).clone()
                u = 0.5 * (1 + torch.erf(z / math.sqrt(2)))
                uniform = lo[j] + (hi[j] - lo[j]) * u  # (D, nj) uniform in the limits
                if std is None:
                    cand[..., cols] = uniform
                else:  # the first half near the current pose, the rest anywhere (a jump)
                    local = x[:, :, None, cols] + z * std[:, None, None, j]
                    far = torch.arange(draws, device=start.device) >= (draws + 1) // 2
                    cand[..., cols] = torch.where(far[:, None], uniform, local)
            if proposals is not None:
                th, ok = proposals[0][:, :, f], proposals[1][:, :, f]  # (B, S, M, J_f)
                extra = x[:, :, None].expand(B, S, th.shape[2], n).clone()
                extra[..., cols] = torch.where(ok[..., None], th.to(x), extra[..., cols])
                cand = torch.cat([cand, extra], 2)
            if cand.shape[2]:
                keep_best(project_to_constraints(model, cand))
    score = -e_best / matcher.config.temperature
    found = CoarseResult(x, score, e_best,
                         torch.full((B,), evaluated[0], dtype=torch.long, device=start.device))
    return found.take(score.argsort(1, descending=True))


def palm_turns(matcher: CoarseMatcher, centre: Tensor, target: Target, draws: int,
               generator: torch.Generator, pose_std: Tensor, propose) -> CoarseResult:
    """Turns of the whole hand: ``draws`` palm poses (t, q) around ``centre``, each with its
    fingers re-fitted to the image's protrusions (every finger tries every proposal for it and
    keeps the one of lowest energy, one finger after the other).

    A palm a little off in orientation is made up for by the joints, in a minimum that moving
    either alone does not leave: turning the palm needs the fingers re-bent at once.

    Args:
        centre: (B, n) the pose to turn (e.g. the best coarse candidate).
        draws: palm poses per sequence, in prior order of normal draws scaled by ``pose_std``.
        pose_std: (B, 6) std of the draws of (t, q).
        propose: maps (B, D, n) starts to finger proposals ``(theta, valid)`` as
            :meth:`~torchhand.coarse.proposals.FingerProposals.propose` (or None: the turns
            keep their fingers).

    Returns:
        The ``draws`` turned poses, lowest energy first (``log_score`` is ``-E / temperature``).
    """
    model = matcher.model
    L = model.layout
    B, n = centre.shape
    z = normal_draws(draws + 1, 6, generator, torch.float64)[1:].to(centre)  # (D, 6), no 0
    start = centre[:, None].expand(B, draws, n).clone()
    palm = torch.arange(L.t.start, L.q.stop, device=centre.device)
    start[..., palm] = centre[:, None, palm] + z * pose_std[:, None]
    start = project_to_constraints(model, start)
    return block_search(matcher, start, target, 0, generator, rounds=1,
                        proposals=propose(start) if propose is not None else None)


def subset_target(target: Target, rows: Tensor) -> Target:
    """The target of sequences ``rows``."""
    if rows.numel() == target.B:
        return target
    return Target(target.mask[rows], target.t[rows], target.dt[rows], target.maps[rows],
                  target.count[rows], target.total[rows], target.truncation, target.grid)
