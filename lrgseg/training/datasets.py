"""Readers that turn labelled datasets as they lie on disk into :class:`~lrgseg.cloud.PointCloud`.

Training and evaluation need ground-truth instances; public datasets ship them in their own layouts.
Every reader here returns a cloud whose ``fields`` hold an int32 ``instance`` (``-1`` = no instance,
else ``0..K-1``) and, where the dataset has classes, an int32 ``semantic``. The clouds are not tied to a
file format (``format == ""``, ``source is None``): write them with :mod:`lrgseg.io` to any format.

Layouts (one function each; :func:`iter_scans` picks one from a path):

* S3DIS: ``Area_N/ROOM/Annotations/CLASS_K.txt``, rows ``x y z r g b`` (:func:`read_s3dis_room`).
* ScanNet v2: ``SCENE/SCENE_vh_clean_2.ply``, ``SCENE_vh_clean_2.0.010000.segs.json`` and
  ``SCENE.aggregation.json`` (:func:`read_scannet_scene`).
* SemanticKITTI: ``sequences/NN/{velodyne,labels}/NNNNNN.{bin,label}``, ``poses.txt``, ``calib.txt``,
  several scans merged as in the LRGNet paper (:func:`read_kitti_sequence`).
* any file that :func:`lrgseg.io.read` reads and that has an instance field (:func:`read_labelled`).
"""

from __future__ import annotations

import glob
import json
import re
import warnings
from collections.abc import Iterator, MutableMapping
from io import BytesIO
from pathlib import Path

import numpy as np
from plyfile import PlyData
from scipy.sparse.csgraph import connected_components

from lrgseg.cloud import PointCloud
from lrgseg.core.voxel import voxel_thin
from lrgseg.errors import InputError
from lrgseg.grow.postprocess import renumber_by_first_point
from lrgseg.io import SUPPORTED_EXTENSIONS, point_files, read

#: S3DIS classes in the order of the dataset's own class list; ``semantic`` is the index in this tuple.
S3DIS_CLASSES = (
    "ceiling",
    "floor",
    "wall",
    "beam",
    "column",
    "window",
    "door",
    "table",
    "chair",
    "sofa",
    "bookcase",
    "board",
    "clutter",
)
#: SemanticKITTI ids from this one up are moving objects, which the paper's staging drops.
KITTI_MOVING = 250

_SCANNET_PLY = "_vh_clean_2.ply"
_SCANNET_SEGS = "_vh_clean_2.0.010000.segs.json"

# Byte classes for repairing damaged text tables.
_NUMERIC = np.zeros(256, bool)
_NUMERIC[list(b"0123456789+-.eE \t\r\n")] = True
_BLANK = np.zeros(256, bool)
_BLANK[list(b" \t\r\n")] = True
# A whitespace-delimited token that is not a decimal number (e.g. "1.2.3", "-", "e5").
_BAD_TOKEN = re.compile(rb"(?<!\S)(?![-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?!\S))\S+")


# --------------------------------------------------------------------------------------------- text


def _read_table(path: Path, ncols: int) -> np.ndarray:
    """Read a whitespace table of ``ncols`` numbers a row, repairing damaged rows with a warning.

    numpy's C text parser (numpy >= 1.23) is as fast as splitting the bytes ourselves, so it reads
    intact files; only a file it rejects goes through :func:`_repair_table`.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data" for empty files
            table = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError:
        return _repair_table(path, ncols)
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if table.size and table.shape[1] != ncols:
        raise InputError(f"{path}: expected {ncols} columns, found {table.shape[1]}")
    return table.reshape(-1, ncols)


def _repair_table(path: Path, ncols: int) -> np.ndarray:
    """Turn stray bytes into blanks and drop rows that still do not hold ``ncols`` numbers.

    S3DIS ships at least one such file (Area_5/hallway_6/Annotations/ceiling_1.txt has a control
    character inside a row). Replacing the byte by a blank restores such a row; rows that stay
    malformed are dropped. Everything is vectorised over the bytes (about 3 s for 1e6 rows); the
    regular-expression scan for malformed numbers runs only when the cleaned text still fails to parse.
    """
    buf = np.frombuffer(path.read_bytes(), np.uint8).copy()
    stray = ~_NUMERIC[buf]
    buf[stray] = ord(" ")
    newline = np.flatnonzero(buf == ord("\n"))
    line_of = np.zeros(len(buf), np.int64)
    line_of[newline[newline + 1 < len(buf)] + 1] = 1
    line_of = np.cumsum(line_of)
    blank = _BLANK[buf]
    token_start = ~blank & np.concatenate(([True], blank[:-1]))
    counts = np.bincount(line_of[token_start], minlength=int(line_of[-1]) + 1 if len(buf) else 0)
    good = counts == ncols
    try:
        values = _parse_rows(buf[good[line_of]], ncols)
    except ValueError:
        bad_starts = [m.start() for m in _BAD_TOKEN.finditer(buf.tobytes())]
        good[line_of[bad_starts]] = False
        values = _parse_rows(buf[good[line_of]], ncols)
    dropped = int(np.count_nonzero(~good & (counts > 0)))
    warnings.warn(
        f"{path}: damaged text: blanked {int(stray.sum())} stray character(s), skipped {dropped} row(s)",
        stacklevel=3,
    )
    return values


def _parse_rows(text: np.ndarray, ncols: int) -> np.ndarray:
    """Parse bytes (a uint8 array) of whitespace-separated numbers, ``ncols`` a row."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
        return np.loadtxt(BytesIO(text.tobytes()), dtype=np.float64, ndmin=2).reshape(-1, ncols)


# -------------------------------------------------------------------------------------------- S3DIS


def _s3dis_class(stem: str) -> int:
    """Class index from an annotation file name ``CLASS_K`` (unknown classes, e.g. stairs, are clutter)."""
    name = stem.rsplit("_", 1)[0].lower()
    return S3DIS_CLASSES.index(name) if name in S3DIS_CLASSES else S3DIS_CLASSES.index("clutter")


def _natural_key(path: Path) -> tuple[str, int, str]:
    """Sort ``chair_2`` before ``chair_10``."""
    prefix, _, number = path.stem.rpartition("_")
    return (prefix, int(number), "") if number.isdigit() else (path.stem, -1, path.name)


def read_s3dis_room(room_dir: str | Path) -> PointCloud:
    """Read one S3DIS room from its ``Annotations`` folder.

    Expected layout: ``ROOM/Annotations/CLASS_K.txt``, each a whitespace table of ``x y z r g b``
    (metres, 0-255 colour) holding one annotated object. The room's own ``ROOM.txt`` is the union of
    these files without labels and is not read.

    Returns fields ``x y z`` (float64), ``red green blue`` (uint8), ``semantic`` (int32, index in
    :data:`S3DIS_CLASSES`) and ``instance`` (int32: one instance per non-empty annotation file, in
    natural file-name order). Rows damaged by stray characters are repaired or skipped with a warning.
    """
    room_dir = Path(room_dir)
    files = sorted((room_dir / "Annotations").glob("*.txt"), key=_natural_key)
    if not files:
        raise InputError(f"{room_dir}: no Annotations/*.txt files (expected an S3DIS room folder)")
    tables = [_read_table(f, 6) for f in files]
    kept = [(f, t) for f, t in zip(files, tables) if len(t)]
    if not kept:
        raise InputError(f"{room_dir}: every annotation file is empty")
    rows = np.concatenate([t for _, t in kept])
    sizes = [len(t) for _, t in kept]
    instance = np.repeat(np.arange(len(kept), dtype=np.int32), sizes)
    semantic = np.repeat(np.array([_s3dis_class(f.stem) for f, _ in kept], dtype=np.int32), sizes)
    rgb = np.clip(np.rint(rows[:, 3:6]), 0, 255).astype(np.uint8)
    cloud = PointCloud.from_arrays(
        rows[:, :3], colors=rgb, red=rgb[:, 0], green=rgb[:, 1], blue=rgb[:, 2], semantic=semantic, instance=instance
    )
    cloud.path = room_dir
    return cloud


# ------------------------------------------------------------------------------------------ ScanNet


def _load_json(path: Path) -> dict:
    if not path.is_file():
        raise InputError(f"{path}: missing (expected beside the ScanNet mesh)")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None


def _scannet_files(path: Path) -> tuple[str, Path]:
    """Scene id and mesh path from a scene folder or the mesh itself."""
    if path.is_dir():
        ply = path / f"{path.name}{_SCANNET_PLY}"
        if not ply.is_file():
            found = sorted(path.glob(f"*{_SCANNET_PLY}"))
            if len(found) != 1:
                raise InputError(f"{path}: expected one *{_SCANNET_PLY} in a ScanNet scene folder, found {len(found)}")
            ply = found[0]
    else:
        ply = path
    if not ply.name.endswith(_SCANNET_PLY):
        raise InputError(f"{ply}: not a ScanNet mesh (name should end in {_SCANNET_PLY})")
    if not ply.is_file():
        raise InputError(f"{ply}: no such file")
    return ply.name[: -len(_SCANNET_PLY)], ply


def read_scannet_scene(path: str | Path, *, label_map: MutableMapping[str, int] | None = None) -> PointCloud:
    """Read a ScanNet v2 scene: mesh vertices with their annotated objects.

    Expected layout (``path`` is the scene folder or its mesh), for scene ``S``:
    ``S_vh_clean_2.ply`` (vertices ``x y z red green blue alpha``), ``S_vh_clean_2.0.010000.segs.json``
    (``segIndices``: one over-segment id per vertex) and ``S.aggregation.json`` (``segGroups``: objects
    with ``objectId``, ``label`` and the over-segment ids in ``segments``).

    ``instance``: objects renumbered ``0..K-1`` in ``objectId`` order; vertices in no object get -1.
    A segment claimed by two objects (a few scenes have this) goes to the one listed first.
    ``semantic``: the object's label string looked up in ``label_map``; labels it lacks are added with
    the next free id, so one dict passed to every scene gives ids that agree across scenes, and the
    dict is the way back to names. Pass e.g. ``{raw_category: nyu40id}`` from ScanNet's
    ``scannetv2-labels.combined.tsv`` for the usual ids. Without ``label_map`` ids are per scene.
    Unannotated vertices get semantic -1.
    """
    scene, ply_path = _scannet_files(Path(path))
    folder = ply_path.parent
    try:
        vertex = PlyData.read(str(ply_path))["vertex"].data
    except Exception as exc:  # noqa: BLE001 (plyfile raises many kinds of errors on damaged files)
        raise InputError(f"{ply_path}: cannot read PLY vertices ({exc})") from None
    n = len(vertex)
    seg_path = folder / f"{scene}{_SCANNET_SEGS}"
    seg_indices = np.asarray(_load_json(seg_path).get("segIndices", []), dtype=np.int64)
    if len(seg_indices) != n:
        raise InputError(f"{seg_path}: {len(seg_indices)} segIndices for {n} mesh vertices")
    agg_path = folder / f"{scene}.aggregation.json"
    groups = _load_json(agg_path).get("segGroups")
    if groups is None:
        raise InputError(f"{agg_path}: no segGroups")

    try:
        labels = [str(g["label"]) for g in groups]
        object_ids = np.array([g["objectId"] for g in groups], dtype=np.int64)
        group_segments = [np.asarray(g["segments"], np.int64).reshape(-1) for g in groups]
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{agg_path}: every segGroups entry needs objectId, label and a list of segments") from None
    label_map = {} if label_map is None else label_map
    for label in labels:
        if label not in label_map:
            label_map[label] = max(label_map.values(), default=-1) + 1
    _, group_instance = np.unique(object_ids, return_inverse=True)
    group_semantic = np.array([label_map[label] for label in labels], dtype=np.int64)

    seg_of_group = np.concatenate(group_segments or [np.zeros(0, np.int64)])
    group_of_seg = np.repeat(np.arange(len(groups)), [len(s) for s in group_segments])
    segments, first = np.unique(seg_of_group, return_index=True)  # first listed group wins
    owner = group_of_seg[first]
    pos = np.clip(np.searchsorted(segments, seg_indices), 0, max(len(segments) - 1, 0))
    hit = (segments[pos] == seg_indices) if len(segments) else np.zeros(n, bool)
    instance = np.full(n, -1, np.int32)
    semantic = np.full(n, -1, np.int32)
    instance[hit] = group_instance[owner[pos[hit]]]
    semantic[hit] = group_semantic[owner[pos[hit]]]

    xyz = np.column_stack([vertex["x"], vertex["y"], vertex["z"]]).astype(np.float64)
    names = vertex.dtype.names
    rgb = np.column_stack([vertex[c] for c in ("red", "green", "blue")]) if "red" in names else None
    fields = {name: np.asarray(vertex[name]) for name in names}
    fields.update(semantic=semantic, instance=instance)
    cloud = PointCloud.from_arrays(xyz, colors=rgb, **fields)
    cloud.path = ply_path
    return cloud


# ------------------------------------------------------------------------------------ SemanticKITTI


def _kitti_calib(path: Path) -> np.ndarray:
    """The 4x4 velodyne-to-camera transform ``Tr`` from ``calib.txt``."""
    if not path.is_file():
        raise InputError(f"{path}: missing (SemanticKITTI sequences carry calib.txt)")
    for line in path.read_text().splitlines():
        key, _, values = line.partition(":")
        if key.strip() == "Tr":
            numbers = np.array(values.split(), dtype=np.float64)
            if numbers.size != 12:
                raise InputError(f"{path}: Tr has {numbers.size} numbers, expected 12")
            return np.vstack([numbers.reshape(3, 4), [0, 0, 0, 1]])
    raise InputError(f"{path}: no 'Tr:' line")


def _kitti_poses(path: Path, upto: int) -> np.ndarray:
    """(N, 4, 4) camera poses from ``poses.txt``: one 3x4 row-major matrix a line."""
    if not path.is_file():
        raise InputError(f"{path}: missing (pass poses=False to merge scans in their own frames)")
    try:
        rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise InputError(f"{path}: not a table of 12 numbers a line ({exc})") from None
    if rows.shape[1] != 12:
        raise InputError(f"{path}: {rows.shape[1]} numbers a line, expected 12")
    if len(rows) < upto:
        raise InputError(f"{path}: {len(rows)} poses, scan {upto - 1} needs one")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = rows.reshape(-1, 3, 4)
    return poses


def _kitti_scan(seq: Path, index: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 4) float32 ``x y z remission`` and (n,) uint32 labels of one scan."""
    bin_path = seq / "velodyne" / f"{index:06d}.bin"
    label_path = seq / "labels" / f"{index:06d}.label"
    for p in (bin_path, label_path):
        if not p.is_file():
            raise InputError(f"{p}: missing")
    points = np.fromfile(bin_path, dtype=np.float32)
    if points.size % 4:
        raise InputError(f"{bin_path}: size is not a multiple of 16 bytes (x y z remission float32)")
    labels = np.fromfile(label_path, dtype=np.uint32)
    if len(labels) * 4 != points.size:
        raise InputError(f"{label_path}: {len(labels)} labels for {points.size // 4} points in {bin_path.name}")
    return points.reshape(-1, 4), labels


def _stuff_instances(xyz: np.ndarray, semantic: np.ndarray, voxel: float, min_voxels: int) -> np.ndarray:
    """Split points into connected same-class 26-neighbour voxel components; small ones get -1.

    One vectorised adjacency (sorted-key look-ups, :func:`lrgseg.core.voxel.adjacency`) and one
    ``connected_components`` per class; classes are few, so the loop never runs over points.
    """
    labels = np.full(len(xyz), -1, np.int64)
    next_id = 0
    for cls in np.unique(semantic):
        idx = np.flatnonzero(semantic == cls)
        grid = voxel_thin(xyz[idx], voxel)
        _, comp = connected_components(grid.neighbors(), directed=False)
        big = np.bincount(comp) > min_voxels
        ids = np.full(len(big), -1, np.int64)
        ids[big] = np.arange(next_id, next_id + big.sum())
        next_id += int(big.sum())
        labels[idx] = grid.expand(ids[comp])
    return labels


def read_kitti_sequence(
    seq_dir: str | Path,
    start: int,
    count: int,
    *,
    voxel: float = 0.3,
    poses: bool = True,
    min_voxels: int = 50,
) -> PointCloud:
    """Merge ``count`` consecutive labelled SemanticKITTI scans into one cloud, as the paper stages them.

    Expected layout of ``seq_dir`` (e.g. ``dataset/sequences/08``): ``velodyne/NNNNNN.bin`` (float32
    ``x y z remission`` rows), ``labels/NNNNNN.label`` (uint32 a point: semantic id in the lower 16 bits,
    instance id in the upper 16), ``poses.txt`` (one 3x4 camera pose a line) and ``calib.txt`` (its
    ``Tr:`` line maps velodyne to camera coordinates).

    Scan ``i`` is moved into the velodyne frame of scan ``start`` by
    ``inv(Tr) @ inv(pose[start]) @ pose[i] @ Tr``, so the first scan keeps its own coordinates and the
    merge stays small in magnitude wherever it lies in the sequence; ``poses=False`` concatenates the
    scans untransformed. Moving classes (semantic id >= 250) are dropped.

    ``instance``: every (semantic, instance id) pair with instance id > 0 is one object (SemanticKITTI
    ids persist across a sequence's scans, so an object seen in several scans stays one). Points with
    instance id 0 ("stuff": road, building, ...; the unlabelled class 0 included, as in the reference)
    are split into connected components of same-class 26-neighbour voxels of ``voxel`` metres, and
    components of more than ``min_voxels`` voxels become objects. The rest get -1: the reference drops
    them, we keep them so a caller can choose. Objects are numbered by their first point.
    ``semantic``: the raw SemanticKITTI id (10 car, 40 road, ...). ``intensity``: remission clipped
    to [0, 1]. No colour (the reference projects the camera images; they are not read here).
    """
    seq = Path(seq_dir)
    if count < 1 or start < 0:
        raise InputError(f"{seq}: need start >= 0 and count >= 1 (got start={start}, count={count})")
    if voxel <= 0:
        raise InputError(f"{seq}: voxel must be positive (got {voxel})")
    if poses:
        tr = _kitti_calib(seq / "calib.txt")
        pose = _kitti_poses(seq / "poses.txt", start + count)
        tr_inv = np.linalg.inv(tr)
        to_first = tr_inv @ np.linalg.inv(pose[start])
    xyz_parts, rem_parts, label_parts = [], [], []
    for i in range(start, start + count):
        points, labels = _kitti_scan(seq, i)
        xyz = points[:, :3].astype(np.float64)
        if poses:
            t = to_first @ pose[i] @ tr
            xyz = xyz @ t[:3, :3].T + t[:3, 3]
        xyz_parts.append(xyz)
        rem_parts.append(points[:, 3])
        label_parts.append(labels)
    xyz = np.concatenate(xyz_parts)
    remission = np.concatenate(rem_parts)
    labels = np.concatenate(label_parts)

    semantic = (labels & 0xFFFF).astype(np.int64)
    keep = semantic < KITTI_MOVING
    xyz, remission, labels, semantic = xyz[keep], remission[keep], labels[keep], semantic[keep]
    thing = (labels >> 16) > 0
    instance = np.full(len(xyz), -1, np.int64)
    _, instance[thing] = np.unique(labels[thing], return_inverse=True)
    try:
        stuff = _stuff_instances(xyz[~thing], semantic[~thing], voxel, min_voxels)
    except ValueError as exc:  # voxel keys beyond the packed range: extent too large for this voxel
        raise InputError(f"{seq}: scans {start}-{start + count - 1}: {exc}") from None
    n_things = int(instance.max(initial=-1)) + 1
    instance[~thing] = np.where(stuff >= 0, stuff + n_things, -1)

    cloud = PointCloud.from_arrays(
        xyz,
        intensity=np.clip(remission, 0.0, 1.0),
        remission=remission,
        semantic=semantic.astype(np.int32),
        instance=renumber_by_first_point(instance),
    )
    cloud.path = seq
    return cloud


# --------------------------------------------------------------------------------------- any file


def read_labelled(path: str | Path, field: str = "instance", *, columns: str | None = None) -> PointCloud:
    """Read any file :func:`lrgseg.io.read` reads and expose its labels as an int32 ``instance`` field.

    ``field`` names the label field (e.g. ``ClusterID`` from PDAL, ``treeID`` from lidR); its values
    are kept as they are (negative, or the field's declared no_data: no instance) and copied into
    ``fields["instance"]`` when the name differs, replacing an ``instance`` field of the file in
    memory only. ``columns`` names the
    columns of text and ``.npy`` tables as for :func:`lrgseg.io.read` (e.g. ``"x,y,z,r,g,b,instance"``).
    """
    cloud = read(path, columns=columns)
    values = cloud.require_field(field)
    no_data = cloud.no_data.get(field)  # a LAS extra dimension's declared no_data: no instance, as evaluate reads it
    if no_data is not None and no_data != -1:
        values = np.where(values == no_data, -1, values)
    if values.dtype.kind == "f":
        if not np.all(np.isfinite(values) & (values == np.round(values))):
            raise InputError(f"{path}: field '{field}' has non-integer values, not instance ids")
    elif values.dtype.kind not in "iu":
        raise InputError(f"{path}: field '{field}' is {values.dtype}, not integer instance ids")
    if values.size and (values.min() < np.iinfo(np.int32).min or values.max() > np.iinfo(np.int32).max):
        raise InputError(f"{path}: field '{field}' has ids beyond the int32 range")
    cloud.fields["instance"] = values.astype(np.int32)
    return cloud


# ---------------------------------------------------------------------------------- layout search


def _kitti_windows(seq: Path, count: int, step: int) -> Iterator[tuple[str, PointCloud]]:
    n = len(list((seq / "velodyne").glob("*.bin")))
    if n == 0:
        raise InputError(f"{seq / 'velodyne'}: no .bin scans")
    size = min(count, n)
    for start in range(0, max(n - size, 0) + 1, step):
        yield f"{seq.name}/{start:06d}", read_kitti_sequence(seq, start, size)


def iter_scans(
    source: str | Path,
    *,
    field: str = "instance",
    columns: str | None = None,
    kitti_scans: int = 20,
    kitti_step: int | None = None,
    label_map: MutableMapping[str, int] | None = None,
) -> Iterator[tuple[str, PointCloud]]:
    """Yield ``(name, cloud)`` for every labelled scan under ``source``, detecting the dataset layout.

    Rules, first match wins:

    1. a glob pattern (``*``, ``?`` or ``[`` in a path that does not exist): each matching file,
       sorted, by :func:`read_labelled`; a ``*_vh_clean_2.ply`` file is a ScanNet scene (rule 3).
    2. S3DIS: ``source/Annotations`` (a room), ``source/*/Annotations`` (an area) or
       ``source/*/*/Annotations`` (the dataset root); names ``AREA/ROOM``.
    3. ScanNet: ``source/*_vh_clean_2.ply`` (a scene) or ``source/*/*_vh_clean_2.ply`` (the ``scans``
       folder); names are scene ids; one ``label_map`` (see :func:`read_scannet_scene`) is shared by
       all scenes of the call so semantic ids agree.
    4. SemanticKITTI: ``source/velodyne`` (a sequence), ``source/*/velodyne`` (``sequences``) or
       ``source/sequences/*/velodyne`` (the dataset root); sequences without ``labels`` (the test
       split) are skipped with a warning. Each sequence yields windows of ``kitti_scans`` scans
       starting every ``kitti_step`` scans (default: back to back), named ``SEQ/START``.
    5. a file, or a folder of files with an extension in :data:`lrgseg.io.SUPPORTED_EXTENSIONS`:
       :func:`read_labelled` on each (with ``field`` and ``columns``), named by file name.
    """
    if kitti_scans < 1 or (kitti_step is not None and kitti_step < 1):
        raise InputError(f"{source}: kitti_scans and kitti_step must be at least 1")
    text = str(source)
    path = Path(source)
    label_map = {} if label_map is None else label_map
    if not path.exists() and any(c in text for c in "*?["):
        files = sorted(Path(p) for p in glob.glob(text, recursive=True) if Path(p).is_file())
        if not files:
            raise InputError(f"{text}: no file matches this pattern")
        for f in files:
            yield from iter_scans(f, field=field, columns=columns, label_map=label_map)
        return
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_file():
        if path.name.endswith(_SCANNET_PLY):
            yield path.name[: -len(_SCANNET_PLY)], read_scannet_scene(path, label_map=label_map)
        else:
            yield path.name, read_labelled(path, field, columns=columns)
        return

    for pattern in ("Annotations", "*/Annotations", "*/*/Annotations"):
        rooms = sorted(p.parent for p in path.glob(pattern) if p.is_dir())
        if rooms:
            for room in rooms:
                yield f"{room.parent.name}/{room.name}", read_s3dis_room(room)
            return

    for pattern in (f"*{_SCANNET_PLY}", f"*/*{_SCANNET_PLY}"):
        meshes = sorted(path.glob(pattern))
        if meshes:
            for mesh in meshes:
                yield mesh.name[: -len(_SCANNET_PLY)], read_scannet_scene(mesh, label_map=label_map)
            return

    for pattern in ("velodyne", "*/velodyne", "sequences/*/velodyne"):
        seqs = sorted(p.parent for p in path.glob(pattern) if p.is_dir())
        if seqs:
            unlabelled = [s.name for s in seqs if not (s / "labels").is_dir()]
            if unlabelled and len(seqs) > 1:
                warnings.warn(f"{path}: skipping sequences without labels: {', '.join(unlabelled)}", stacklevel=2)
                seqs = [s for s in seqs if s.name not in unlabelled]
            for seq in seqs:
                yield from _kitti_windows(seq, kitti_scans, kitti_step or kitti_scans)
            return

    try:
        files = point_files(path)
    except InputError:
        raise InputError(
            f"{path}: no labelled scans found (looked for S3DIS Annotations/, ScanNet *{_SCANNET_PLY}, "
            f"SemanticKITTI velodyne/, or files ending in {' '.join(SUPPORTED_EXTENSIONS)})"
        ) from None
    for f in files:
        yield f.name, read_labelled(f, field, columns=columns)
