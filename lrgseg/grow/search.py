"""Policies that decide add/remove per step, and the search strategies of paper section III-E.

A *policy* maps a batch of regions to add probabilities for every frontier point and remove
probabilities for every removal candidate: :class:`NetworkPolicy` runs LRGNet (all regions of a
batch in one forward pass), :class:`OraclePolicy` reads a ground-truth field (tests, diagnostics).

Strategies:

* ``greedy``: thresholds 0.5, deterministic;
* ``restart-np`` / ``restart-ml``: ``restarts`` stochastic runs from the same seed, advanced in
  lockstep so each step is one batched forward pass; keep the largest region (np) or the one with
  the highest summed step log-likelihood (ml; the reference's accumulator bug is not reproduced);
* ``beam-np`` / ``beam-ml``: a beam of ``beam_width`` regions, each expanded by ``beam_width``
  stochastic candidates per step (all in one forward pass), best ``beam_width`` kept.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from lrgseg.grow.engine import GrowContext, Region, _contains, centre, sample_positions
from lrgseg.grow.network import LRGNet

from lrgseg.grow import BATCH_REGIONS, STRATEGIES
_EPS = 1e-6


@dataclass
class Decision:
    p_add: np.ndarray  #: probability for each frontier point
    p_remove: np.ndarray  #: probability for each removal candidate
    candidates: np.ndarray  #: the removal candidates the probabilities refer to


class NetworkPolicy:
    """LRGNet decisions; every frontier point is scored with the global feature of a J-sample."""

    def __init__(self, model: LRGNet, device: torch.device, features: np.ndarray):
        self.model = model.eval()
        self.device = device
        self.features = torch.from_numpy(np.ascontiguousarray(features, dtype=np.float32)).to(device)
        self.features_np = features
        self.I = model.config.inlier_points
        self.J = model.config.neighbor_points
        self.reach = model.config.reach  #: the growing neighbourhood the network was trained with

    @torch.inference_mode()
    def __call__(self, ctx: GrowContext, regions: list[Region], rngs: list[np.random.Generator]) -> list[Decision]:
        """One forward pass for all ``regions``; region i samples with ``rngs[i]``."""
        inl_idx, distinct, picked, medians, cands = [], [], [], [], []
        offset = 0
        for r, rng in zip(regions, rngs):
            inl = r.members[sample_positions(len(r.members), self.I, rng)]
            inl_idx.append(inl)
            distinct.append(inl[:min(len(r.members), self.I)])
            picked.append(offset + sample_positions(len(r.frontier), self.J, rng)[:min(len(r.frontier), self.J)])
            offset += len(r.frontier)
            medians.append(centre(self.features_np, r.members))
            cands.append(ctx.removal_candidates(r))
        tensor = lambda a: torch.from_numpy(a).to(self.device)  # noqa: E731
        owner = lambda parts: tensor(np.repeat(np.arange(len(parts)), [len(p) for p in parts]))  # noqa: E731
        feats = self.features
        med = tensor(np.stack(medians).astype(np.float32))  # (B, F)
        frame = self.model.region_frame(feats[tensor(np.stack(inl_idx))][..., :3] - med[:, None, :3])
        fronts = [r.frontier for r in regions]
        io, fo, co = owner(distinct), owner(fronts), owner(cands)
        rem, add = self.model.step_logits(
            frame, feats[tensor(np.concatenate(distinct))] - med[io], io,
            feats[tensor(np.concatenate(fronts))] - med[fo], fo, tensor(np.concatenate(picked)),
            feats[tensor(np.concatenate(cands))] - med[co], co)
        p_add = torch.sigmoid(add).double().cpu().numpy()
        p_rem = torch.sigmoid(rem).double().cpu().numpy()
        a_split = np.cumsum([len(f) for f in fronts])[:-1]
        c_split = np.cumsum([len(c) for c in cands])[:-1]
        return [Decision(pa, pr, c) for pa, pr, c in zip(np.split(p_add, a_split), np.split(p_rem, c_split), cands)]


class OraclePolicy:
    """Decisions from a ground-truth instance per point: add what belongs to the seed's instance,
    remove what does not.  With it the engine must reproduce the ground truth."""

    reach = 1

    def __init__(self, truth: np.ndarray):
        self.truth = np.asarray(truth)

    def __call__(self, ctx: GrowContext, regions: list[Region], rngs) -> list[Decision]:
        out = []
        for r in regions:
            target = self.truth[r.seed]
            cand = ctx.removal_candidates(r)
            out.append(Decision((self.truth[r.frontier] == target).astype(float),
                                (self.truth[cand] != target).astype(float), cand))
        return out


def _decide(ctx: GrowContext, region: Region, d: Decision, rng, stochastic: bool) -> Region:
    if not stochastic:  # greedy: thresholds, and no log-likelihood (only the -ml strategies read it)
        return ctx.apply(region, region.frontier[d.p_add > 0.5], d.candidates[d.p_remove > 0.5])
    take_add = rng.random(len(d.p_add)) < d.p_add
    take_rem = rng.random(len(d.p_remove)) < d.p_remove
    loglik = _step_loglik(d.p_add, take_add) + _step_loglik(d.p_remove, take_rem)
    return ctx.apply(region, region.frontier[take_add], d.candidates[take_rem], loglik)


def _step_loglik(p: np.ndarray, taken: np.ndarray) -> float:
    """Mean log-likelihood of the sampled decisions (0 for an empty set)."""
    if len(p) == 0:
        return 0.0
    p = np.clip(p, _EPS, 1 - _EPS)
    return float(np.mean(np.where(taken, np.log(p), np.log1p(-p))))


def _advance(ctx, regions: list[Region], policy, rngs: list, stochastic: bool) -> list[Region]:
    """One step for every unfinished region, in one policy call; region i draws from ``rngs[i]``."""
    live = [i for i, r in enumerate(regions) if not r.done]
    if not live:
        return regions
    decisions = policy(ctx, [regions[i] for i in live], [rngs[i] for i in live])
    out = list(regions)
    for i, d in zip(live, decisions):
        out[i] = _decide(ctx, regions[i], d, rngs[i], stochastic)
    return out


def grow_restart(ctx: GrowContext, seed: int, policy, rng, *, restarts: int = 10, score: str = "np") -> Region:
    runs = [ctx.start(seed) for _ in range(restarts)]
    while not all(r.done for r in runs):
        runs = _advance(ctx, runs, policy, [rng] * restarts, stochastic=True)
    values = [len(r.members) if score == "np" else r.loglik for r in runs]
    return runs[int(np.argmax(values))]


def grow_beam(ctx: GrowContext, seed: int, policy, rng, *, width: int = 3, score: str = "np") -> Region:
    beam = [ctx.start(seed)]
    if beam[0].done:
        return beam[0]

    def value(r: Region) -> float:
        return len(r.members) if score == "np" else r.loglik

    while True:
        parents = [r for r in beam if not r.done]
        candidates = [p for p in parents for _ in range(width)]
        expanded = _advance(ctx, candidates, policy, [rng] * len(candidates), stochastic=True)
        children = [c for c in expanded if c.stop != "noexpand"]  # a candidate must add something
        if not children:  # no candidate of any beam entry could grow: the best entry is final
            beam[0].stop = beam[0].stop or "noexpand"
            return beam[0]
        children.sort(key=value, reverse=True)  # stable: ties keep generation order
        beam = children[:width]
        if beam[0].done:
            return beam[0]


def grow(strategy: str, ctx: GrowContext, seed: int, policy, rng, *, restarts: int = 10, beam_width: int = 3):
    """Grow one region from ``seed`` with a stochastic strategy (greedy: :func:`grow_greedy`)."""
    kind, _, score = strategy.partition("-")
    if kind == "restart":
        return grow_restart(ctx, seed, policy, rng, restarts=restarts, score=score)
    if kind == "beam":
        return grow_beam(ctx, seed, policy, rng, width=beam_width, score=score)
    raise ValueError(f"unknown search strategy {strategy!r}; choose from {', '.join(STRATEGIES)}")


#: How far down the seed order :func:`grow_greedy` looks for seeds to start beside the head.
_SEED_LOOKAHEAD = 1024


def grow_greedy(ctx: GrowContext, policy, *, seed: int = 0, batch: int = BATCH_REGIONS, progress=None) -> list[Region]:
    """Greedy regions from every seed in :meth:`GrowContext.seeds` order, ``batch`` of them growing
    in lockstep (one policy call per step); returns them in seed order.  ``batch`` 1 is growing
    one region after another.

    Besides the first seed whose turn has not come yet (the *head*), seeds are started that no
    growing region holds or borders.  Where regions meet, seed order decides, as if the earlier
    region had grown first: it ignores later regions and takes their points when it adds them,
    and a later region treats the current points of an earlier one as finished.  A region is final
    once it is done and all earlier ones are final.  Each region samples from its own random
    stream (seeded by ``seed`` and its seed point), so regions that never meet grow exactly as
    they would one after another.
    """
    order = ctx.seeds()
    n = len(order)
    passed = np.zeros(n, dtype=bool)  #: per point: its turn as a seed is over
    owner = np.full(n, n, dtype=np.int64)  #: per point: seed position of the growing region holding it (n: none)
    busy = np.zeros(n, dtype=bool)  #: scratch: frontier points of growing regions
    window: dict[int, tuple[Region, np.random.Generator]] = {}  #: seed position -> growing region
    final: list[Region] = []
    done_points, head = 0, 0

    def take(pos: int, points: np.ndarray) -> None:
        """``points`` join the region at ``pos``: later regions holding some of them lose them."""
        for other in np.unique(owner[points]):
            if other == n or other == pos:
                continue
            r = window[int(other)][0]
            lost = points[owner[points] == other]
            r.members = r.members[~_contains(lost, r.members)]
            r.recent = [x[~_contains(lost, x)] for x in r.recent]
            if len(r.members) == 0:  # its seed and all it had: grown again if its turn comes
                del window[int(other)]
        owner[points] = pos

    def start(pos: int) -> None:
        point = int(order[pos])
        region = ctx.start(point)
        take(pos, region.members)
        window[pos] = (region, np.random.default_rng((seed, point)))

    while True:
        while head < n and (passed[order[head]] or ctx.visited[order[head]]):
            head += 1
        if head == n:
            return final
        if head not in window:
            start(head)
        region, _ = window[head]
        if region.done:
            del window[head]
            ctx.finish(region)
            owner[region.members] = n
            passed[region.seed] = True
            final.append(region)
            for pos in [p for p in window if ctx.visited[order[p]]]:  # seed taken: never grown in turn
                owner[window.pop(pos)[0].members] = n
            done_points += len(region.members)
            if progress is not None:
                progress(done_points)
            continue
        if len(window) < batch:
            fronts = [r.frontier for r, _ in window.values()]
            busy[np.concatenate(fronts)] = True
            ahead = np.arange(head + 1, min(n, head + 1 + _SEED_LOOKAHEAD))
            points = order[ahead]
            for pos in ahead[~passed[points] & ~ctx.visited[points] & (owner[points] == n) & ~busy[points]]:
                if len(window) == batch:
                    break
                if pos in window or busy[order[pos]] or owner[order[pos]] != n:  # or next to one started now
                    continue
                start(int(pos))
                fronts.append(window[int(pos)][0].frontier)
                busy[fronts[-1]] = True
            busy[np.concatenate(fronts)] = False
        growing, views = [], []
        for pos in sorted(window):
            r = window[pos][0]
            if r.done:
                continue
            r.frontier = r.frontier[~ctx.visited[r.frontier]]
            # Points held by an earlier region are out of reach, as if it had grown first; a region
            # with nothing else in reach waits (they come back if that region drops them).
            visible = r.frontier[owner[r.frontier] >= pos]
            if len(r.frontier) == 0:
                r.stop = "noneighbor"
            elif len(visible):
                growing.append(pos)
                views.append(replace(r, frontier=visible))
        rngs = [window[p][1] for p in growing]
        for pos, view, d in zip(growing, views, policy(ctx, views, rngs) if growing else []):
            if pos not in window:  # emptied by an earlier region this step
                continue
            r = window[pos][0]
            keep = owner[view.frontier] >= pos  # not taken by an earlier region this step
            add = view.frontier[(d.p_add > 0.5) & keep]
            remove = d.candidates[(d.p_remove > 0.5) & (owner[d.candidates] == pos)]
            after = ctx.apply(r, add, remove)
            owner[after.rejected[~_contains(r.rejected, after.rejected)]] = n
            take(pos, add)
            window[pos] = (after, window[pos][1])


def segment_scan(ctx: GrowContext, policy, *, strategy: str = "greedy", seed: int = 0,
                 restarts: int = 10, beam_width: int = 3, batch_regions: int = BATCH_REGIONS,
                 progress=None) -> tuple[np.ndarray, list[Region]]:
    """Grow regions from every seed in ascending curvature and label them 0..K-1 in growing order
    (small ones are dropped and filled in afterwards, :func:`lrgseg.baselines.fill_unlabelled`).
    Greedy grows ``batch_regions`` regions in lockstep (:func:`grow_greedy`; 1: one after another).
    Returns labels per kept point and every region grown, for diagnostics."""
    if batch_regions < 1:
        raise ValueError(f"batch_regions {batch_regions}: must be 1 or more")
    if strategy == "greedy":
        regions = grow_greedy(ctx, policy, seed=seed, batch=batch_regions, progress=progress)
    else:
        rng = np.random.default_rng(seed)
        regions = []
        for s in ctx.seeds():
            if ctx.visited[s]:
                continue
            region = grow(strategy, ctx, int(s), policy, rng, restarts=restarts, beam_width=beam_width)
            ctx.finish(region)
            regions.append(region)
            if progress is not None:
                progress(int(ctx.visited.sum()))
    labels = np.full(len(ctx.scan), -1, dtype=np.int32)
    for k, region in enumerate(regions):
        labels[region.members] = k
    return labels, regions
