"""The region-growing simulation that turns labelled scans into training samples (paper III-C).

Regions are grown from seeds (in random order for half of the scans, in the inference order of
ascending curvature for the other half) with the engine that inference uses (same frontier, same
removal window, same termination), but decisions come from the ground truth with deliberate
mistakes: each add/remove decision is flipped with a probability that starts at 0.2-0.4 and decays
by ``mistake_decay`` per step, so the network sees both clean and messy regions and learns to
repair them.  Stored targets are always the exact ground truth; only the path is noisy.

Most steps of a region are plain growth inside one object; the decisions that matter happen where a
region meets another instance.  A region keeps its *informative* steps (some neighbour or inlier
has a negative target) first and only a few plain ones (``max_samples_per_region``); kept in order,
the samples would be almost all positive add targets with no wrong inlier.

Fixes of the reference (docs/design.md): mistakes are paused only for
the step after a stalled one, not for the rest of the region (bug 7); medians come from the whole
region as at inference (bug 11); regions of any size are marked finished as at inference (bug 8).

Samples are stored compactly as float16 shards (``.npz``, one per scene batch) that training
memory-maps: ``inliers`` (S, I, F), ``neighbors`` (S, J, F), ``remove`` (S, I) and ``add`` (S, J) uint8.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.core.features import Scan, prepare_scan
from lrgseg.grow.engine import GrowContext, centre, sample_indices


@dataclass
class SimulationSettings:
    inlier_points: int = 256
    neighbor_points: int = 256
    mistake_choices: tuple[float, ...] = (0.2, 0.3, 0.4)
    mistake_decay: float = 0.005
    max_steps: int = 300
    detour_probability: float = 0.0  #: chance per step of a patch-shaped mistake (see simulate_scan)
    detour_steps: int = 3  #: a detour follows the other instance for 1 to this many steps
    max_detours: int = 2  #: per region
    reach: int = 1  #: growing neighbourhood in voxels, as at inference (see lrgseg.grow.engine)
    normal_reach: int = 1  #: the normals' voxel block, as at inference (see lrgseg.core.features.voxel_block_normals)
    normals_k: int = 0  #: > 0: normals over this many nearest raw points, as at inference (see knn_normals)
    max_samples_per_region: int = 40  #: informative steps first, so big regions don't dominate
    plain_fraction: float = 0.25  #: share of a region's kept samples that may be plain growth
    isolated_share: float = 0.5  #: share of scans simulated in isolated mode (see simulate_scan)
    regions_per_instance: int = 3
    max_samples_per_scene: int = 4000


@dataclass
class Samples:
    inliers: np.ndarray
    neighbors: np.ndarray
    remove: np.ndarray
    add: np.ndarray

    def __len__(self) -> int:
        return len(self.add)

    @classmethod
    def concatenate(cls, parts: list[Samples]) -> Samples:
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("inliers", "neighbors", "remove", "add")))

    def save(self, path: str | Path) -> None:
        from lrgseg.io.atomic import atomic_output  # lrgseg.io pulls in the readers

        with atomic_output(path) as stream:
            np.savez(stream, inliers=self.inliers, neighbors=self.neighbors, remove=self.remove, add=self.add)

    @classmethod
    def load(cls, path: str | Path) -> Samples:
        with np.load(path) as data:
            return cls(data["inliers"], data["neighbors"], data["remove"], data["add"])


def simulate_scan(
    scan: Scan,
    truth: np.ndarray,
    rng: np.random.Generator,
    settings: SimulationSettings = SimulationSettings(),
    trace: list | None = None,
) -> Samples:
    """Grow noisy regions over one prepared scan and record samples of their steps.

    Sequential mode grows from every seed in turn and finishes each region, as inference does, so
    regions meet finished neighbours.  Isolated mode grows ``regions_per_instance`` regions per
    instance without finishing any, so every region meets its instance's real boundaries: in
    sequential mode the table of a table-top scene is grown first and the objects are then isolated
    (measured: 2-4 % informative steps on synthetic table-tops).

    Random flips scatter single wrong points, but the mistake that costs most at inference is
    coherent: a table's region creeps into an object standing on it, step by step.  So with
    ``detour_probability`` per step a region follows one neighbouring instance for a few steps as
    if it belonged to it (adding its frontier points, keeping them), then goes back to the truth:
    the recorded steps should teach the add head to stop at a patch already taken by mistake and
    the remove head to drop it.  It fragmented tables more than it saved objects (docs/design.md),
    so it is off by default and the bundled network is trained without it.

    ``trace``, when given, receives one dict per simulated step (indices, target, mistake
    probabilities, the instance a detour follows or -1) so that tests can check the targets, the
    mistake schedule and the detours.
    """
    s = settings
    ctx = GrowContext(scan, reach=s.reach, max_steps=s.max_steps)
    feats = scan.features
    rows: list[tuple] = []
    isolated = rng.random() < s.isolated_share
    if isolated:  # a few seeds per instance, each region grown as if it were the first
        per_instance = [np.nonzero(truth == k)[0] for k in np.unique(truth[truth >= 0])]
        order = np.concatenate(
            [rng.choice(m, min(len(m), s.regions_per_instance), replace=False) for m in per_instance]
        )
        order = rng.permutation(order)
    else:
        order = rng.permutation(len(scan)) if rng.random() < 0.5 else ctx.seeds()
    for seed in order:
        if ctx.visited[seed] or truth[seed] < 0:
            continue
        target = truth[seed]
        region = ctx.start(int(seed))
        p_add, p_rem = rng.choice(s.mistake_choices, 2)
        calm = False  # mistakes are paused for the step after a stalled one
        intruder, detour_left, detours = -1, 0, 0
        steps: list[tuple] = []
        while not region.done:
            inl = sample_indices(region.members, s.inlier_points, rng)
            nb = sample_indices(region.frontier, s.neighbor_points, rng)
            med = centre(feats, region.members)
            steps.append(((feats[inl] - med), (feats[nb] - med), truth[inl] != target, truth[nb] == target))
            front = truth[region.frontier]
            may_detour = s.detour_probability and not detour_left and detours < s.max_detours
            if may_detour and rng.random() < s.detour_probability:
                others = front[(front >= 0) & (front != target)]
                if len(others):
                    intruder, detour_left = int(rng.choice(others)), int(rng.integers(1, s.detour_steps + 1))
                    detours += 1
            if trace is not None:
                trace.append(
                    {
                        "seed": int(seed),
                        "target": target,
                        "inliers": inl,
                        "neighbors": nb,
                        "median": med,
                        "p_add": float(p_add),
                        "p_remove": float(p_rem),
                        "calm": calm,
                        "detour": intruder if detour_left else -1,
                    }
                )
            cand = ctx.removal_candidates(region)
            cand_truth = truth[cand]
            add_gt = front == target
            rem_gt = cand_truth != target
            if detour_left:  # follow the other instance: add its frontier points, keep its members
                add_gt |= front == intruder
                rem_gt &= cand_truth != intruder
                detour_left -= 1
            if not add_gt.any() and not rem_gt.any():
                break  # nothing left that the ground truth would change: the region is complete
            if not calm:
                add_gt = add_gt ^ (rng.random(len(add_gt)) < p_add)
                rem_gt = rem_gt ^ (rng.random(len(rem_gt)) < p_rem)
            before = len(region.members)
            region = ctx.apply(region, region.frontier[add_gt], cand[rem_gt])
            calm = len(region.members) <= before
            p_add, p_rem = max(p_add - s.mistake_decay, 0.0), max(p_rem - s.mistake_decay, 0.0)
        if not isolated:
            ctx.finish(region)
        rows.extend(_keep_informative(steps, s, rng))
        if len(rows) >= s.max_samples_per_scene:
            break
    if not rows:
        f = feats.shape[1]
        return Samples(
            np.zeros((0, s.inlier_points, f), np.float16),
            np.zeros((0, s.neighbor_points, f), np.float16),
            np.zeros((0, s.inlier_points), np.uint8),
            np.zeros((0, s.neighbor_points), np.uint8),
        )
    inliers, neighbors, remove, add = zip(*rows)
    return Samples(
        np.stack(inliers).astype(np.float16),
        np.stack(neighbors).astype(np.float16),
        np.stack(remove).astype(np.uint8),
        np.stack(add).astype(np.uint8),
    )


def _keep_informative(steps: list[tuple], s: SimulationSettings, rng: np.random.Generator) -> list[tuple]:
    """At most ``max_samples_per_region`` steps: informative ones first, plain ones up to a share."""
    informative = [i for i, st in enumerate(steps) if st[2].any() or not st[3].all()]
    plain = [i for i, st in enumerate(steps) if not (st[2].any() or not st[3].all())]
    n_inf = min(len(informative), s.max_samples_per_region)
    n_plain = min(
        len(plain), max(1, int(s.plain_fraction * s.max_samples_per_region)), s.max_samples_per_region - n_inf + 1
    )
    chosen = list(rng.choice(informative, n_inf, replace=False)) if n_inf else []
    chosen += list(rng.choice(plain, n_plain, replace=False)) if n_plain else []
    return [steps[i] for i in sorted(chosen)]


@dataclass
class Augmentation:
    """Scene-level augmentation for real-world transfer (all optional, drawn per scene)."""

    rotate: bool = True  #: any rotation about the vertical axis, plus the paper's x/y swap and flips
    jitter: float = 0.05  #: Gaussian noise on coordinates, in voxels
    keep_min: float = 0.6  #: keep a random fraction in [keep_min, 1] of the points (density changes)
    colour_shift: float = 0.08  #: per-channel gain/offset spread
    colour_dropout: float = 0.25  #: probability that a scan is used without colour or intensity
    illumination: float = 0.4  #: largest amplitude of a smooth brightness field over the scene (0: off)

    def apply(
        self, cloud: PointCloud, voxel_size: float, rng: np.random.Generator, field: str = "instance"
    ) -> PointCloud:
        xyz = cloud.local_xyz()
        n = len(xyz)
        keep = rng.random(n) < rng.uniform(self.keep_min, 1.0) if self.keep_min < 1 else np.ones(n, bool)
        xyz = xyz[keep]
        if self.rotate:
            a = rng.uniform(0, 2 * np.pi)
            rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
            if rng.random() < 0.5:
                rot = rot @ np.diag([1.0, -1.0, 1.0])  # mirror: the flips of the paper's D4 set
            xyz = xyz @ rot.T
        xyz = xyz + rng.normal(0, self.jitter * voxel_size, xyz.shape)
        colors = None if cloud.colors is None else cloud.colors[keep]
        intensity = None if cloud.intensity is None else cloud.intensity[keep]
        if colors is not None and self.colour_shift:
            gain = 1 + rng.normal(0, self.colour_shift, 3)
            colors = np.clip(colors * gain + rng.normal(0, self.colour_shift / 2, 3), 0, 1)
        if self.illumination:
            light = illumination_field(xyz, rng, rng.uniform(0, self.illumination))
            colors = None if colors is None else np.clip(colors * light[:, None], 0, 1)
            intensity = None if intensity is None else np.clip(intensity * light, 0, 1)
        if rng.random() < self.colour_dropout:
            colors = intensity = None
        return PointCloud.from_arrays(xyz, colors=colors, intensity=intensity, **{field: cloud.fields[field][keep]})


def illumination_field(xyz: np.ndarray, rng: np.random.Generator, amplitude: float, waves: int = 3) -> np.ndarray:
    """A brightness gain per point, 1 +- ``amplitude``, varying smoothly over the scene (a sum of
    ``waves`` random plane waves, wavelengths 0.5-2 scene extents).

    Why: the generator lights a scene with one directional light, so a flat surface comes out evenly
    bright, while real light falls off and vignettes; without this the network reads lighting
    changes as boundaries (docs/design.md).
    """
    extent = max(float(np.ptp(xyz, axis=0).max()), 1e-9) if len(xyz) else 1.0
    field = np.zeros(len(xyz))
    for _ in range(waves):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        wavelength = extent * rng.uniform(0.5, 2.0)
        field += np.cos(2 * np.pi * (xyz @ direction) / wavelength + rng.uniform(0, 2 * np.pi))
    return 1.0 + amplitude * field / waves


def simulate_cloud(
    cloud: PointCloud,
    voxel_size: float,
    rng: np.random.Generator,
    *,
    field: str = "instance",
    augmentation: Augmentation | None = None,
    settings: SimulationSettings = SimulationSettings(),
) -> Samples:
    """Augment (optionally), prepare and simulate one labelled cloud."""
    if augmentation is not None:
        cloud = augmentation.apply(cloud, voxel_size, rng, field)
    finite = cloud.finite_mask()
    scan = prepare_scan(
        cloud, voxel_size, points_mask=finite, normal_reach=settings.normal_reach, normals_k=settings.normals_k
    )
    truth = np.asarray(cloud.fields[field])[finite][scan.grid.kept]
    return simulate_scan(scan, truth, rng, settings)
