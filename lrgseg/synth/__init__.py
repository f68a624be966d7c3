"""Procedural, seeded synthetic scans with instance labels: the bundled network's only training data.

``generate_scene(kind, seed, **options)`` builds a random scene of analytic primitives and scans it
with a simulated sensor (see :mod:`.scanner`), returning a :class:`~lrgseg.cloud.PointCloud` with
two int32 fields: ``instance`` (0..K-1, one id per object, ids contiguous; every point labelled
except in ``scannet``, where unannotated points are -1) and
``semantic`` (class codes, see :mod:`.semantics`). Coordinates are metres, float64. The same kind,
seed and options give identical output; all randomness comes from ``np.random.default_rng(seed)``.

Scene kinds
-----------
``tabletop``  Kinect-like RGB-D view of objects on a table, in the camera frame (x right, y down,
              z ahead) like the mOSD scans, thinned to 5 mm; ~25k-75k points. See :mod:`.tabletop`.
``clutter``   a crowded ``tabletop``: 8-24 objects, a third of them flat (books, boards, lids,
              plates), mostly touching and often in similar colours. See :mod:`.tabletop`.
``room``      S3DIS-like room (walls, doors, windows, beams, columns, furniture, clutter) scanned by
              1-3 terrestrial scanners; z up, floor at 0; ~100k-300k points. See :mod:`.room`.
``scannet``   a furnished home room reconstructed from hand-held RGB-D video with Open3D's TSDF fusion
              (needs Open3D), its mesh vertices randomly subsampled to 50,000 like ScanNet's evaluation
              rooms; z up; unannotated points are -1 in both fields. See :mod:`.scannet`.
``outdoor``   a 60-100 m lidar tile (terrain, buildings, trees, cars, poles, fences, bushes) from a
              mobile, terrestrial or airborne scanner; z up; ~190k-550k points. See :mod:`.outdoor`.

Options (all kinds)
-------------------
color : bool | None
    Give RGB colours. None (default) picks at random: nearly always for ``tabletop`` and ``clutter``
    (an RGB-D camera), usually for ``room``, in some tiles only for ``outdoor``.
intensity : bool | None
    Give lidar-like intensity in [0, 1]. None (default) picks at random (never for ``tabletop``,
    where a camera has none; in ``outdoor`` tiles it is often the only attribute).
points_scale : float
    Multiplies the number of points (rays), default 1.
noise : float
    Multiplies every random sensor error (depth noise, colour noise, intensity speckle); 0 gives
    exact surfaces (and no depth quantisation). Default 1.

Kind-specific options
---------------------
tabletop, clutter: ``n_objects`` (default random 1-12; clutter 8-24), ``frame`` ("camera" default,
or "world": z up, table
top at z = 0), ``voxel`` (thinning voxel in m, default 0.005; None keeps every pixel).
room: ``n_scanners`` (default random 1-3).
scannet: ``n_points`` (points kept of the fused mesh, default 50,000, times ``points_scale``),
``n_frames`` (camera frames, default random 90-139), ``misregistration`` (m, default 0: a failed
loop closure that fuses the later frames this far off; the room and frames stay the seed's), ``soft``
(default 0: furniture of sharp boxes; 1: sofas, beds, cushions, pillows, curtains and bags rounded as
upholstery is, 2-8 cm; the room stays the seed's).
outdoor: ``sensor`` ("mobile", "terrestrial", "airborne"; default random), ``offset`` (None default,
a 3-tuple added to every coordinate, or "random" for a UTM-like offset), ``size`` (tile edge in m,
default random 60-100).
"""

from __future__ import annotations

import numpy as np

from lrgseg.cloud import PointCloud

from .semantics import SEMANTIC_CLASSES

SCENE_KINDS = ("tabletop", "clutter", "room", "scannet", "outdoor")

# chance that color / intensity is present when the option is None, per kind
_COLOR_ODDS = {"tabletop": 0.95, "clutter": 0.95, "room": 0.85, "scannet": 1.0, "outdoor": 0.5}
_INTENSITY_ODDS = {"tabletop": 0.0, "clutter": 0.0, "room": 0.4, "scannet": 0.0, "outdoor": 0.7}

__all__ = ["SCENE_KINDS", "SEMANTIC_CLASSES", "generate_scene", "seed_range"]


def generate_scene(
    kind: str,
    seed: int,
    *,
    color: bool | None = None,
    intensity: bool | None = None,
    points_scale: float = 1.0,
    noise: float = 1.0,
    **options,
) -> PointCloud:
    """Generate one labelled synthetic scan of ``kind`` (one of :data:`SCENE_KINDS`) from ``seed``."""
    if kind not in SCENE_KINDS:
        raise ValueError(f"unknown scene kind {kind!r}; choose one of {', '.join(SCENE_KINDS)}")
    if points_scale <= 0 or noise < 0:
        raise ValueError("points_scale must be > 0 and noise >= 0")
    rng = np.random.default_rng(seed)
    if color is None:
        color = bool(rng.random() < _COLOR_ODDS[kind])
    if intensity is None:
        intensity = bool(rng.random() < _INTENSITY_ODDS[kind])
    if kind in ("tabletop", "clutter"):
        from .tabletop import CLUTTER, generate

        if kind == "clutter":
            options["crowding"] = CLUTTER
    elif kind == "room":
        from .room import generate
    elif kind == "scannet":
        from .scannet import generate
    else:
        from .outdoor import generate
    return generate(
        rng, color=bool(color), intensity=bool(intensity), points_scale=points_scale, noise=noise, **options
    )


def seed_range(text: str) -> range:
    """Seeds from ``"N"`` or ``"FIRST-LAST"`` (inclusive, FIRST <= LAST); ValueError for anything else."""
    first, _, last = text.partition("-")
    seeds = range(int(first), int(last or first) + 1)
    if not seeds:
        raise ValueError(f"seed range {text!r} is empty")
    return seeds
