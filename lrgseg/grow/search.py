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

from dataclasses import dataclass

import numpy as np
import torch

from lrgseg.core.voxel import pack_keys
from lrgseg.grow import STRATEGIES
from lrgseg.grow.cpu_step import CpuStep
from lrgseg.grow.engine import GrowContext, Region, centre, sample_positions
from lrgseg.grow.network import LRGNet, per_row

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
        self.features32 = np.ascontiguousarray(features, dtype=np.float32)
        self.features = torch.from_numpy(self.features32).to(device)
        self.features_np = features
        #: one region on the CPU (every greedy step) runs the numpy form of the step (lrgseg.grow.cpu_step)
        self.cpu_step = CpuStep(model) if device.type == "cpu" else None
        self.inlier_points = model.config.inlier_points
        self.neighbor_points = model.config.neighbor_points
        self.reach = model.config.reach  #: the growing neighbourhood the network was trained with

    @torch.inference_mode()
    def __call__(self, ctx: GrowContext, regions: list[Region], rng: np.random.Generator) -> list[Decision]:
        padded, inliers, frontier, sampled, medians, cands = [], [], [], [], [], []
        offset = 0
        for r in regions:
            pos = sample_positions(len(r.members), self.inlier_points, rng)
            padded.append(r.members[pos])
            inliers.append(r.members[pos[: len(r.members)]])  # the distinct ones (see sample_positions)
            pos = sample_positions(len(r.frontier), self.neighbor_points, rng)
            sampled.append(offset + pos[: len(r.frontier)])
            offset += len(r.frontier)
            frontier.append(r.frontier)
            medians.append(centre(self.features_np, r.members))
            cands.append(ctx.removal_candidates(r))
        if self.cpu_step is not None and len(regions) == 1:
            p_rem, p_add = self.cpu_step.probabilities(
                self.features32, medians[0].astype(np.float32), padded[0], inliers[0], frontier[0], sampled[0], cands[0]
            )
            return [Decision(p_add, p_rem, cands[0])]
        med = self._tensor(np.stack(medians).astype(np.float32))  # (B, F)
        frame = self.model.region_frame(self.features[self._tensor(np.stack(padded))] - med[:, None])
        # one gather and one centring for the three row sets (inliers, frontier, removal candidates)
        parts = (inliers, frontier, cands)
        sizes = [[len(p) for p in part] for part in parts]
        owner = self._tensor(np.concatenate([np.repeat(np.arange(len(regions)), size) for size in sizes]))
        x = self.features[self._tensor(np.concatenate([i for part in parts for i in part]))] - per_row(med, owner)
        ends = np.cumsum([sum(size) for size in sizes])
        rows = [(x[a:b], owner[a:b]) for a, b in zip([0, *ends[:-1]], ends)]
        remove, add = self.model.step_logits(frame, *rows[0], *rows[1], self._tensor(np.concatenate(sampled)), *rows[2])
        p_add = torch.sigmoid(add).double().cpu().numpy()
        p_rem = torch.sigmoid(remove).double().cpu().numpy()
        if len(regions) == 1:
            return [Decision(p_add, p_rem, cands[0])]
        a_split = np.cumsum(sizes[1])[:-1]
        c_split = np.cumsum(sizes[2])[:-1]
        return [Decision(pa, pr, c) for pa, pr, c in zip(np.split(p_add, a_split), np.split(p_rem, c_split), cands)]

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(array).to(self.device)


class OraclePolicy:
    """Decisions from a ground-truth instance per point: add what belongs to the seed's instance,
    remove what does not.  With it the engine must reproduce the ground truth."""

    reach = 1

    def __init__(self, truth: np.ndarray):
        self.truth = np.asarray(truth)

    def __call__(self, ctx: GrowContext, regions: list[Region], rng: np.random.Generator) -> list[Decision]:
        out = []
        for r in regions:
            target = self.truth[r.seed]
            cand = ctx.removal_candidates(r)
            out.append(
                Decision(
                    (self.truth[r.frontier] == target).astype(float), (self.truth[cand] != target).astype(float), cand
                )
            )
        return out


def _decide(ctx: GrowContext, region: Region, d: Decision, rng, stochastic: bool) -> Region:
    if not stochastic:  # greedy: no strategy reads its log-likelihood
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


def _advance(ctx, regions: list[Region], policy, rng, stochastic: bool) -> list[Region]:
    """One step for every unfinished region, in one policy call."""
    live = [i for i, r in enumerate(regions) if not r.done]
    if not live:
        return regions
    decisions = policy(ctx, [regions[i] for i in live], rng)
    out = list(regions)
    for i, d in zip(live, decisions):
        out[i] = _decide(ctx, regions[i], d, rng, stochastic)
    return out


def grow_greedy(ctx: GrowContext, seed: int, policy, rng) -> Region:
    region = ctx.start(seed)
    while not region.done:
        region = _advance(ctx, [region], policy, rng, stochastic=False)[0]
    return region


def grow_restart(ctx: GrowContext, seed: int, policy, rng, *, restarts: int = 10, score: str = "np") -> Region:
    runs = [ctx.start(seed) for _ in range(restarts)]
    while not all(r.done for r in runs):
        runs = _advance(ctx, runs, policy, rng, stochastic=True)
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
        expanded = _advance(ctx, [p for p in parents for _ in range(width)], policy, rng, stochastic=True)
        children = [c for c in expanded if c.stop != "noexpand"]  # a candidate must add something
        if not children:  # no candidate of any beam entry could grow: the best entry is final
            beam[0].stop = beam[0].stop or "noexpand"
            return beam[0]
        children.sort(key=value, reverse=True)  # stable: ties keep generation order
        beam = children[:width]
        if beam[0].done:
            return beam[0]


def grow(strategy: str, ctx: GrowContext, seed: int, policy, rng, *, restarts: int = 10, beam_width: int = 3):
    """Grow one region from ``seed`` with the named strategy."""
    if strategy == "greedy":
        return grow_greedy(ctx, seed, policy, rng)
    kind, _, score = strategy.partition("-")
    if kind == "restart":
        return grow_restart(ctx, seed, policy, rng, restarts=restarts, score=score)
    if kind == "beam":
        return grow_beam(ctx, seed, policy, rng, width=beam_width, score=score)
    raise ValueError(f"unknown search strategy {strategy!r}; choose from {', '.join(STRATEGIES)}")


_MASK64 = (1 << 64) - 1


def _mix64(z: int) -> int:
    """splitmix64's finaliser: a bijective scramble of a 64-bit integer."""
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    return z ^ (z >> 31)


class RegionStreams:
    """A random stream per region, keyed by ``seed`` and the region's seed voxel.

    One PCG64 generator whose state is set for each region: creating a Generator per region costs
    about 20 µs, which scans of thousands of small regions (vegetation in outdoor LiDAR) feel; setting
    a state costs a few.  The returned generator is reused for the next region."""

    def __init__(self, seed: int):
        self.salt = _mix64(int(seed) & _MASK64)
        self.bits = np.random.PCG64(seed)
        self.rng = np.random.Generator(self.bits)
        self.state = self.bits.state

    def __call__(self, key: int) -> np.random.Generator:
        a = _mix64((key ^ self.salt) & _MASK64)
        b, c, d = _mix64(a ^ 0x9E3779B97F4A7C15), _mix64(a ^ 0xD1B54A32D192ED03), _mix64(a ^ 0x8CB92BA72F3D8DD7)
        self.state["state"] = {"state": (a << 64) | b, "inc": ((c << 64) | d) | 1}
        self.state["has_uint32"], self.state["uinteger"] = 0, 0
        self.bits.state = self.state
        return self.rng


def segment_scan(
    ctx: GrowContext,
    policy,
    *,
    strategy: str = "greedy",
    seed: int = 0,
    restarts: int = 10,
    beam_width: int = 3,
    progress=None,
) -> tuple[np.ndarray, list[Region]]:
    """Grow regions from every seed in ascending curvature and label them 0..K-1 in growing order
    (small ones are dropped and filled in afterwards, :func:`lrgseg.baselines.fill_unlabelled`).
    Returns labels per kept point and every region grown, for diagnostics.

    Each region draws its samples from its own random stream, seeded by ``seed`` and its seed
    voxel's key: a region's growth then depends only on which points earlier regions took, never on
    how many draws they made, so a tile grows the regions of the untiled scan (lrgseg.scale)."""
    keys = pack_keys(ctx.scan.grid.keys)
    streams = RegionStreams(seed)
    labels = np.full(len(ctx.scan), -1, dtype=np.int32)
    regions: list[Region] = []
    taken = int(ctx.visited.sum())  # counted on, not re-summed: a region takes only points not yet taken
    for s in ctx.seeds():
        if ctx.visited[s]:
            continue
        rng = streams(int(keys[s]))
        region = grow(strategy, ctx, int(s), policy, rng, restarts=restarts, beam_width=beam_width)
        ctx.finish(region)
        labels[region.members] = len(regions)
        regions.append(region)
        taken += len(region.members)
        if progress is not None:
            progress(taken)
    return labels, regions
