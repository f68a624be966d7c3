"""Normals, curvature and the per-point features the network eats.

Why these features (paper section III-B, with two changes for scale independence):

* coordinates are in **voxel units** (``xyz / voxel_size``), so one network serves a 5 mm table-top
  scan, a 10 cm room and a 30 cm outdoor merge: growing only ever looks a few voxels ahead;
* the reference's room-normalised coordinates (``(xyz - min) / (max - min)``) are dropped, because
  they depend on the scene's extent and mean nothing on a 1 km tile;
* curvature is ``3 * lambda_min / sum(lambda)`` in [0, 1] instead of being divided by the scan's
  maximum, again so that no feature depends on what else is in the scan;
* colour is optional: RGB when present, else intensity as grey, else zeros (the network is trained
  with colour dropout so that all three work).

The growing engine subtracts the region's median from every column (:func:`FEATURE_COLUMNS`), as
the paper does for x, y, colour, normal and curvature; here z is centred too (no absolute height).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from lrgseg.cloud import PointCloud
from lrgseg.core.voxel import VoxelGrid, cube_offsets, pack_keys, packed_offsets, voxel_keys, voxel_thin

#: Names of the feature columns, in order.
FEATURE_COLUMNS = ("x", "y", "z", "r", "g", "b", "nx", "ny", "nz", "curvature")
NUM_FEATURES = len(FEATURE_COLUMNS)
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _shift_matrix(offset: np.ndarray) -> np.ndarray:
    """The linear map that re-expresses voxel statistics [n, s, ss] relative to a centre ``offset`` away.

    With d' = d + o: n' = n, s' = s + n o, ss'_ab = ss_ab + s_a o_b + o_a s_b + n o_a o_b.
    """
    o = np.asarray(offset, dtype=np.float64)
    shift = np.eye(10)
    shift[1:4, 0] = o
    for c, (a, b) in enumerate(_PAIRS):
        shift[4 + c, 0] = o[a] * o[b]
        shift[4 + c, 1 + a] += o[b]
        shift[4 + c, 1 + b] += o[a]
    return shift


def _eigen_normals(cov: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest-eigenvalue eigenvectors and ``lambda_min / sum(lambda)`` of batched 3x3 covariances (float64)."""
    evals, evecs = np.linalg.eigh(cov)
    normals = evecs[:, :, 0]
    total = evals.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        curvature = np.where(total > 0, np.abs(evals[:, 0]) / total, 0.0)
    # Fewer than 3 points cannot define a plane: report a vertical-agnostic zero normal and flat curvature.
    degenerate = count < 3
    normals[degenerate] = 0.0
    curvature[degenerate] = 0.0
    return normals, curvature


def voxel_block_normals(xyz: np.ndarray, grid: VoxelGrid, reach: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """PCA normals of every kept point over all raw points in the (2 reach + 1)^3 voxels around it.

    ``reach`` 1 is the reference's 3x3x3 neighbourhood.  A wider block suits sensors whose depth
    noise is comparable to the voxel (RGB-D cameras at 5 mm, see ``ModelConfig.normal_reach``).
    The sums come from per-voxel sufficient statistics
    (count, sum, sum of outer products, each relative to its voxel centre so that no precision is
    lost far from the origin) that are shifted linearly to the centre voxel and summed over the
    block, then one batched ``eigh``.  Cost: O(N) to accumulate plus (2 reach + 1)^3 sorted look-ups.
    """
    size = grid.voxel_size
    m = len(grid)
    d = np.asarray(xyz, dtype=np.float64) / size - grid.keys[grid.inverse]  # voxel units, |d| <= 0.5
    # Sufficient statistics per voxel: [n, sum d (3), sum d_a d_b for the 6 pairs a <= b].
    columns = [np.ones(len(d))] + [d[:, a] for a in range(3)] + [d[:, a] * d[:, b] for a, b in _PAIRS]
    stats = np.stack([np.bincount(grid.inverse, c, minlength=m) for c in columns], axis=1)

    packed = pack_keys(grid.keys)  # voxel_thin leaves the keys sorted by their packed value
    total = np.zeros((m, 10))
    offsets = cube_offsets(reach, centre=True)
    for off, shift in zip(offsets, packed_offsets(offsets)):
        probe = packed + shift  # packing is linear in the key
        pos = np.minimum(np.searchsorted(packed, probe), max(m - 1, 0))
        hit = np.flatnonzero(packed[pos] == probe)  # most probes of a surface find an empty voxel
        total[hit] += stats[pos[hit]] @ _shift_matrix(off).T
    n_tot = total[:, 0]
    mean = total[:, 1:4] / n_tot[:, None]
    cov = np.empty((m, 3, 3))
    for c, (a, b) in enumerate(_PAIRS):
        cov[:, a, b] = cov[:, b, a] = total[:, 4 + c] / n_tot - mean[:, a] * mean[:, b]
    normals, curvature = _eigen_normals(cov, n_tot)
    return normals.astype(np.float32), curvature.astype(np.float32)


def neighborhood_normals(xyz: np.ndarray, idx: np.ndarray, *, chunk: int = 200_000) -> tuple[np.ndarray, np.ndarray]:
    """float64 PCA normals and ``lambda_min / sum(lambda)`` of each neighbourhood ``idx`` (rows of
    indices into ``xyz``, PCL's ``NormalEstimation``), in chunks to bound memory at ``chunk * k`` points."""
    normals = np.empty((len(idx), 3))
    curvature = np.empty(len(idx))
    for start in range(0, len(idx), chunk):
        nb = xyz[idx[start : start + chunk]]
        d = nb - nb.mean(axis=1, keepdims=True)
        cov = np.matmul(d.transpose(0, 2, 1), d) / idx.shape[1]  # batched BLAS: ~10x faster than einsum here
        normals[start : start + chunk], curvature[start : start + chunk] = _eigen_normals(
            cov, np.full(len(nb), idx.shape[1])
        )
    return normals, curvature


def knn_normals(
    xyz: np.ndarray, k: int = 30, *, query: np.ndarray | None = None, chunk: int = 200_000
) -> tuple[np.ndarray, np.ndarray]:
    """float32 PCA normals over the ``k`` nearest neighbours (Open3D's ``KDTreeSearchParamKNN`` neighbourhood).

    ``query`` (default: all points) selects where normals are wanted; neighbours come from ``xyz``.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    query = xyz if query is None else np.asarray(query, dtype=np.float64)
    k = int(min(k, len(xyz)))
    tree = cKDTree(xyz)
    normals = np.empty((len(query), 3), np.float32)
    curvature = np.empty(len(query), np.float32)
    for start in range(0, len(query), chunk):  # the neighbour search in chunks too
        q = query[start : start + chunk]
        idx = tree.query(q, k=k, workers=-1)[1].reshape(len(q), k)
        normals[start : start + chunk], curvature[start : start + chunk] = neighborhood_normals(xyz, idx, chunk=chunk)
    return normals, curvature


def color_channels(cloud: PointCloud) -> np.ndarray | None:
    """RGB in [0, 1], else intensity as grey, else None."""
    if cloud.colors is not None:
        return cloud.colors
    if cloud.intensity is not None:
        return np.repeat(cloud.intensity[:, None], 3, axis=1)
    return None


def feature_matrix(
    points_vox: np.ndarray, colors: np.ndarray | None, normals: np.ndarray, curvature: np.ndarray
) -> np.ndarray:
    """Stack the :data:`FEATURE_COLUMNS` (coordinates already in voxel units)."""
    rgb = np.zeros((len(points_vox), 3), np.float32) if colors is None else colors.astype(np.float32) - 0.5
    return np.concatenate(
        [points_vox.astype(np.float32), rgb, np.abs(normals), 3.0 * curvature[:, None]], axis=1
    ).astype(np.float32)


@dataclass
class Scan:
    """A cloud prepared for growing: kept points, their features and their voxel adjacency."""

    grid: VoxelGrid
    points: np.ndarray  #: (M, 3) float64 recentred coordinates of the kept points (cloud units)
    colors: np.ndarray | None  #: (M, 3) float32 colour (RGB or grey intensity) or None
    normals: np.ndarray  #: (M, 3) float32 unit normals (sign arbitrary)
    curvature: np.ndarray  #: (M,) float32 lambda_min / sum(lambda)
    features: np.ndarray  #: (M, F) float32, see FEATURE_COLUMNS
    voxel_size: float
    normal_reach: int = 1  #: the voxel block the normals were estimated over (see voxel_block_normals)

    def __len__(self) -> int:
        return len(self.points)

    @functools.cached_property
    def neighbors(self) -> sparse.csr_matrix:
        """(M, M) 26-voxel adjacency, built on first use: networks growing with a wider reach
        (lrgseg.grow.engine) never need it, the classical baselines do."""
        return self.grid.neighbors()


#: walls are "dominant" when the fourfold mean direction of the vertical surfaces' normals is at least
#: this long (1: every wall along two perpendicular directions; a round or cluttered scan is near 0)
WALL_STRENGTH = 0.3
#: smaller turns are left out: the grid already lies along the walls (a generated room is exact)
MIN_WALL_TURN_DEG = 1.0


def wall_yaw(xyz: np.ndarray, sample: int = 5_000) -> float:
    """The angle (radians, -45 to 45 degrees) by which the scan's dominant walls stand off the x and y
    axes, or 0 where it has none (z up).

    Why: a voxel grid that runs along a room's walls thins each wall into one clean layer, while a
    wall at 30 degrees becomes a staircase whose normals and neighbourhoods the network reads worse
    (docs/experiments/real-rooms.md, "Rooms off the grid's axes"); classical growing hardly cares.
    Real scans come at any yaw.  From kNN-15 normals of an evenly strided sample: the vertical, flat
    ones (|nz| < 0.2, curvature < 0.05) vote with their azimuth four times over (walls at right angles
    agree), as ScanNet's axis alignment and Manhattan-world estimators do."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if len(xyz) < 100:
        return 0.0
    xyz = xyz[:: max(1, len(xyz) // (5 * sample))]  # a wall's direction needs no more than 25,000 points
    normals, curvature = knn_normals(xyz, 15, query=xyz[:: max(1, len(xyz) // sample)])
    wall = (np.abs(normals[:, 2]) < 0.2) & (curvature < 0.05)
    if wall.sum() < 50:
        return 0.0
    vote = np.exp(4j * np.arctan2(normals[wall, 1], normals[wall, 0]).astype(np.float64)).mean()
    yaw = float(np.angle(vote) / 4)
    return yaw if abs(vote) >= WALL_STRENGTH and abs(np.degrees(yaw)) >= MIN_WALL_TURN_DEG else 0.0


def turned(xyz: np.ndarray, yaw: float) -> np.ndarray:
    """``xyz`` turned about the z axis by ``-yaw``: walls standing ``yaw`` off the axes come onto them."""
    c, s = np.cos(yaw), np.sin(yaw)
    out = xyz.copy()
    out[:, 0], out[:, 1] = c * xyz[:, 0] + s * xyz[:, 1], -s * xyz[:, 0] + c * xyz[:, 1]
    return out


def prepare_scan(
    cloud: PointCloud,
    voxel_size: float,
    *,
    points_mask: np.ndarray | None = None,
    normal_reach: int = 1,
    origin: np.ndarray | None = None,
    normals_k: int = 0,
    align_walls: bool = False,
) -> Scan:
    """Thin ``cloud`` to one point per voxel and compute everything growing needs.

    ``points_mask`` restricts the work to some points (e.g. the finite ones); the grid's ``inverse``
    then indexes the masked points.  ``normal_reach``: see :func:`voxel_block_normals`.  ``origin``
    (default: the cloud's own) fixes the voxel grid, so that tiles of one cloud share its grid.
    ``normals_k`` > 0 takes each kept point's normal over its ``normals_k`` nearest raw points instead
    (:func:`knn_normals`, before thinning, as PCL does): a neighbourhood that follows the scan's own
    density rather than the voxel block.  ``align_walls`` turns the points about the vertical first
    (:func:`wall_yaw`), so that the grid runs along the walls; the scan's points are in that frame.
    """
    xyz = cloud.xyz - (cloud.origin if origin is None else origin)
    colors = color_channels(cloud)
    if points_mask is not None:
        xyz = xyz[points_mask]
        colors = None if colors is None else colors[points_mask]
    if align_walls and (yaw := wall_yaw(xyz)):
        xyz = turned(xyz, yaw)
    grid = voxel_thin(xyz, voxel_size)
    if normals_k > 0:
        normals, curvature = knn_normals(xyz, normals_k, query=xyz[grid.kept])
    else:
        normals, curvature = voxel_block_normals(xyz, grid, normal_reach)
    points = xyz[grid.kept]
    kept_colors = None if colors is None else colors[grid.kept]
    features = feature_matrix(points / voxel_size, kept_colors, normals, curvature)
    return Scan(
        grid=grid,
        points=points,
        colors=kept_colors,
        normals=normals,
        curvature=curvature,
        features=features,
        voxel_size=float(voxel_size),
        normal_reach=int(normal_reach),
    )


#: The least median number of occupied voxels in the 3x3x3 block around an occupied voxel for a
#: voxel size to be kept: a surface cut by the grid fills 9 or more, a sparse random sample far fewer.
MIN_BLOCK_OCCUPANCY = 7
#: The voxel size is raised only while the cloud keeps at least this many occupied voxels (a handful
#: of scattered points has no surfaces to fill).
MIN_VOXELS = 1000


def _occupied(xyz: np.ndarray, voxel_size: float) -> np.ndarray:
    """Sorted packed keys of the occupied voxels."""
    return np.unique(pack_keys(voxel_keys(xyz - np.median(xyz, axis=0), voxel_size)))


def block_occupancy(xyz: np.ndarray, voxel_size: float, sample: int = 20_000, seed: int = 0) -> float:
    """Median count of occupied voxels in the 3x3x3 block around an occupied voxel (itself included)."""
    packed = _occupied(np.asarray(xyz, dtype=np.float64), voxel_size)
    rng = np.random.default_rng(seed)
    probe = packed[rng.choice(len(packed), min(sample, len(packed)), replace=False)]
    zero = int(pack_keys(np.zeros((1, 3), np.int64))[0])
    count = np.zeros(len(probe))
    for off in cube_offsets(1, centre=True):
        shifted = probe + int(pack_keys(off[None])[0]) - zero
        pos = np.minimum(np.searchsorted(packed, shifted), len(packed) - 1)
        count += packed[pos] == shifted
    return float(np.median(count))


def _one_two_five(value: float) -> float:
    """The 1-2-5 step nearest ``value`` (on a log scale)."""
    exponent = np.floor(np.log10(value))
    steps = np.array([1.0, 2.0, 5.0, 10.0]) * 10.0**exponent
    return float(steps[np.argmin(np.abs(np.log(steps / value)))])


def suggest_voxel_size(xyz: np.ndarray, sample: int = 20_000, seed: int = 0, max_steps: int = 3) -> float:
    """A voxel size from the cloud's own spacing: about 1.5 times the median nearest-neighbour distance,
    rounded to a 1-2-5 step, so that voxel neighbours are the points' natural neighbours.

    A randomly subsampled mesh (a reconstructed room) has clumped points: its nearest-neighbour
    distance is half its mean spacing, and at that voxel its surfaces are full of empty voxels, which
    the network reads as boundaries. The size is then raised by 1-2-5 steps (at most ``max_steps``)
    until surfaces fill the grid (:data:`MIN_BLOCK_OCCUPANCY`), as long as :data:`MIN_VOXELS` stay
    occupied; regular scans keep the first size.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    rng = np.random.default_rng(seed)
    probe = xyz[rng.choice(len(xyz), min(sample, len(xyz)), replace=False)]
    # The nearest *distinct* neighbour among the 8 nearest: quantised LAS coordinates repeat points.
    dist, _ = cKDTree(xyz).query(probe, k=min(8, len(xyz)))
    dist = np.where(dist > 0, dist, np.inf).reshape(len(probe), -1).min(axis=1)
    dist = dist[np.isfinite(dist)]
    spacing = float(np.median(dist)) if len(dist) else 0.0
    if not np.isfinite(spacing) or spacing <= 0:
        raise ValueError("cannot estimate a voxel size: the points have no spacing (all identical?)")
    size = _one_two_five(1.5 * spacing)
    for _ in range(max_steps):
        if block_occupancy(xyz, size, sample, seed) >= MIN_BLOCK_OCCUPANCY:
            break
        bigger = _one_two_five(size * 2.2)  # the next 1-2-5 step up
        if len(_occupied(xyz, bigger)) < MIN_VOXELS:
            break
        size = bigger
    return size


__all__ = [
    "FEATURE_COLUMNS",
    "MIN_BLOCK_OCCUPANCY",
    "NUM_FEATURES",
    "Scan",
    "block_occupancy",
    "feature_matrix",
    "knn_normals",
    "neighborhood_normals",
    "prepare_scan",
    "suggest_voxel_size",
    "voxel_block_normals",
    "voxel_keys",
]
