"""Voxel thinning with a map back to every original point, and voxel-hash neighbourhood look-ups.

Region growing runs on one point per voxel (the first in file order, as the paper does), so that
density differences between scanners and ranges do not matter; labels computed on the thinned
cloud are then written for every input point through :attr:`VoxelGrid.inverse`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

# 21 bits per axis after shifting: keys span +-1,048,575 voxels (10 km at 5 mm, 600 km at 30 cm).
_BITS = 21
_HALF = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


def cube_offsets(reach: int, *, centre: bool = False) -> np.ndarray:
    """The offsets within Chebyshev distance ``reach``, in lexicographic order: ``(2 reach + 1)^3`` with
    ``centre``, else the ``(2 reach + 1)^3 - 1`` without the voxel itself."""
    if reach < 1:
        raise ValueError("the neighbourhood reach must be at least one voxel")
    span = np.arange(-reach, reach + 1)
    offsets = np.stack(np.meshgrid(span, span, span, indexing="ij"), axis=-1).reshape(-1, 3)
    return (offsets if centre else offsets[np.any(offsets != 0, axis=1)]).astype(np.int64)


#: The 26 offsets of a voxel's neighbourhood (the voxel itself excluded).
NEIGHBOR_OFFSETS = cube_offsets(1)


def voxel_keys(xyz: np.ndarray, voxel_size: float) -> np.ndarray:
    """Integer voxel coordinates ``round(xyz / voxel_size)`` (coordinates should be recentred first)."""
    return np.round(np.asarray(xyz, dtype=np.float64) / voxel_size).astype(np.int64)


def pack_keys(keys: np.ndarray) -> np.ndarray:
    """Pack (M, 3) integer voxel keys into sortable int64 scalars."""
    shifted = keys + _HALF
    if shifted.size and (shifted.min() < 0 or shifted.max() > _MASK):
        raise ValueError("voxel keys out of range: recentre the coordinates or use a larger voxel size")
    return (shifted[:, 0] << (2 * _BITS)) | (shifted[:, 1] << _BITS) | shifted[:, 2]


@dataclass
class VoxelGrid:
    """One kept point per occupied voxel and the map from every input point to its voxel."""

    keys: np.ndarray  #: (M, 3) int64 voxel coordinates of the kept points
    kept: np.ndarray  #: (M,) int64 index of the first input point of each voxel
    inverse: np.ndarray  #: (N,) int64 voxel row of every input point
    voxel_size: float

    def __len__(self) -> int:
        return len(self.kept)

    def expand(self, voxel_labels: np.ndarray) -> np.ndarray:
        """Labels for every input point from labels of the kept points."""
        return np.asarray(voxel_labels)[self.inverse]

    def neighbors(self) -> sparse.csr_matrix:
        """Boolean (M, M) adjacency of the 26-voxel neighbourhood, by sorted-key look-ups."""
        return adjacency(self.keys)


def voxel_thin(xyz: np.ndarray, voxel_size: float) -> VoxelGrid:
    """Keep the first point of every ``voxel_size`` voxel; remember where every point went."""
    if voxel_size <= 0:
        raise ValueError("voxel size must be positive")
    keys = voxel_keys(xyz, voxel_size)
    packed = pack_keys(keys)
    _, kept, inverse = np.unique(packed, return_index=True, return_inverse=True)
    # np.unique orders voxels by key; keep that order (it is spatially coherent and deterministic).
    return VoxelGrid(
        keys=keys[kept],
        kept=kept.astype(np.int64),
        inverse=inverse.astype(np.int64).ravel(),
        voxel_size=float(voxel_size),
    )


def packed_offsets(offsets: np.ndarray) -> np.ndarray:
    """What each key offset (K, 3) adds to a packed key: packing is linear while no axis leaves its range."""
    return pack_keys(np.asarray(offsets, dtype=np.int64).reshape(-1, 3)) - pack_keys(np.zeros((1, 3), np.int64))


def _check_shifted_range(keys: np.ndarray, offsets: np.ndarray) -> None:
    """Raise as packing would if any key plus offset leaves the packed range (checked on the extremes)."""
    if len(keys) and len(offsets):
        pack_keys(np.stack([keys.min(axis=0) + offsets.min(axis=0), keys.max(axis=0) + offsets.max(axis=0)]))


def _find(sorted_keys: np.ndarray, probe: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which of the packed keys ``probe`` are among the packed ``sorted_keys``, and where."""
    pos = np.searchsorted(sorted_keys, probe)
    pos[pos == len(sorted_keys)] = 0
    hit = sorted_keys[pos] == probe if len(sorted_keys) else np.zeros(len(probe), bool)
    return hit, pos


def isolated_share(keys: np.ndarray, sample: int = 10_000, seed: int = 0) -> float:
    """Share of (a sample of) the voxels ``keys`` none of whose 26 neighbours is occupied: near 1 when the
    voxel is far smaller than the point spacing, so that no region can grow."""
    packed = pack_keys(keys)
    sorted_keys = np.sort(packed)
    # Probes in index order, which for voxel_thin's keys is packed order: the look-ups walk the keys once.
    picked = np.sort(np.random.default_rng(seed).choice(len(keys), min(sample, len(keys)), replace=False))
    _check_shifted_range(keys[picked], NEIGHBOR_OFFSETS)
    found = np.zeros(len(picked), bool)
    for shift in packed_offsets(NEIGHBOR_OFFSETS):
        found |= _find(sorted_keys, packed[picked] + shift)[0]
    return float(1.0 - found.mean()) if len(picked) else 0.0


def adjacency(keys: np.ndarray, offsets: np.ndarray = NEIGHBOR_OFFSETS) -> sparse.csr_matrix:
    """Sparse adjacency between distinct voxel keys that differ by one of ``offsets``.

    Offsets that share (dx, dy) differ only in the packed key's lowest bits (z), so the keys they
    can hit form one run of the sorted keys: one vectorised ``searchsorted`` finds each run's start
    and the run is read forward, a cheap gather per z step.  A reach-2 cube (124 offsets) costs 25
    searches instead of 124; no Python loop runs over points.
    """
    m = len(keys)
    packed = pack_keys(keys)
    order = np.argsort(packed)
    sorted_keys = packed[order]
    _check_shifted_range(keys, offsets)
    offsets = np.asarray(offsets, dtype=np.int64).reshape(-1, 3)
    rows, cols = [], []
    for column in np.unique(offsets[:, :2], axis=0):
        dz = offsets[(offsets[:, :2] == column).all(axis=1), 2]
        low, high = int(dz.min()), int(dz.max())
        wanted = np.zeros(high - low + 1, bool)
        wanted[dz - low] = True
        base = packed + packed_offsets(np.array([[*column, 0]]))[0]
        start = np.searchsorted(sorted_keys, base + low)
        for step in range(high - low + 1):
            pos = start + step
            found = pos < m
            pos[~found] = 0
            rise = sorted_keys[pos] - base - low  # the hit's dz - low, when it is in the run
            found &= (rise >= 0) & (rise <= high - low)
            found[found] = wanted[rise[found]]
            rows.append(np.flatnonzero(found))
            cols.append(order[pos[found]])
    r = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    c = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    mat = sparse.csr_matrix((np.ones(len(r), dtype=bool), (r, c)), shape=(m, m))
    mat.sort_indices()
    return mat
