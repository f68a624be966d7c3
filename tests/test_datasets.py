"""Dataset readers against tiny datasets written here in each dataset's exact on-disk layout."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from lrgseg.errors import InputError
from lrgseg.training.datasets import (
    S3DIS_CLASSES,
    iter_scans,
    read_kitti_sequence,
    read_labelled,
    read_s3dis_room,
    read_scannet_scene,
)

# ------------------------------------------------------------------------------------------ S3DIS


def _rows(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([np.round(rng.random((n, 3)) * 5, 3), rng.integers(0, 256, (n, 3))])


def _write_rows(path: Path, rows: np.ndarray, extra: str = "") -> None:
    lines = [f"{x:.3f} {y:.3f} {z:.3f} {int(r)} {int(g)} {int(b)}" for x, y, z, r, g, b in rows]
    path.write_bytes(("\n".join(lines) + "\n" + extra).encode("latin-1"))


@pytest.fixture
def s3dis_area(tmp_path: Path) -> Path:
    """Area_1 with office_1 (4 objects, one file damaged) and hallway_2 (1 object)."""
    ann = tmp_path / "Area_1" / "office_1" / "Annotations"
    ann.mkdir(parents=True)
    _write_rows(ann / "chair_10.txt", _rows(3, 1))
    _write_rows(ann / "chair_2.txt", _rows(5, 2))
    _write_rows(ann / "stairs_1.txt", _rows(4, 3))
    # A control character where a blank should be (repaired), and two rows that stay malformed (dropped).
    _write_rows(ann / "wall_1.txt", _rows(2, 4), extra="1.5 2.5 3.5 10 20\x1030\n1.2.3 0 0 0 0 0\n1.0 2.0\n")
    (tmp_path / "Area_1" / "office_1" / "office_1.txt").write_text("0 0 0 0 0 0\n")  # unlabelled union
    hall = tmp_path / "Area_1" / "hallway_2" / "Annotations"
    hall.mkdir(parents=True)
    _write_rows(hall / "floor_1.txt", _rows(6, 5))
    return tmp_path / "Area_1"


def test_s3dis_room_instances_classes_and_repair(s3dis_area: Path) -> None:
    with pytest.warns(UserWarning, match=r"wall_1.txt: damaged text: blanked 1 stray .* skipped 2 row"):
        cloud = read_s3dis_room(s3dis_area / "office_1")
    # Natural file order: chair_2, chair_10, stairs_1, wall_1 (2 intact rows + 1 repaired).
    assert cloud.fields["instance"].dtype == np.int32
    np.testing.assert_array_equal(cloud.fields["instance"], np.repeat([0, 1, 2, 3], [5, 3, 4, 3]))
    chair, clutter, wall = (S3DIS_CLASSES.index(c) for c in ("chair", "clutter", "wall"))
    np.testing.assert_array_equal(cloud.fields["semantic"], np.repeat([chair, chair, clutter, wall], [5, 3, 4, 3]))
    np.testing.assert_allclose(cloud.xyz[:5], _rows(5, 2)[:, :3])
    np.testing.assert_allclose(cloud.xyz[-1], [1.5, 2.5, 3.5])
    np.testing.assert_array_equal(cloud.fields["red"][-1:], [10])
    np.testing.assert_array_equal(cloud.fields["blue"][-1:], [30])
    np.testing.assert_allclose(cloud.colors[:5], _rows(5, 2)[:, 3:] / 255, atol=1e-6)


def test_s3dis_missing_annotations(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no Annotations"):
        read_s3dis_room(tmp_path)


# ---------------------------------------------------------------------------------------- ScanNet


def _scannet_scene(root: Path, scene: str, seg_indices: list[int], groups: list[tuple[int, str, list[int]]]) -> Path:
    folder = root / scene
    folder.mkdir(parents=True)
    n = len(seg_indices)
    vertex = np.zeros(
        n,
        dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")],
    )
    vertex["x"] = np.arange(n)
    vertex["red"] = 200
    vertex["alpha"] = 255
    face = np.array([([0, 1, 2],)], dtype=[("vertex_indices", "i4", (3,))])
    PlyData([PlyElement.describe(vertex, "vertex"), PlyElement.describe(face, "face")]).write(
        str(folder / f"{scene}_vh_clean_2.ply")
    )
    (folder / f"{scene}_vh_clean_2.0.010000.segs.json").write_text(
        json.dumps({"sceneId": scene, "segIndices": seg_indices})
    )
    seg_groups = [{"id": i, "objectId": o, "label": lab, "segments": segs} for i, (o, lab, segs) in enumerate(groups)]
    (folder / f"{scene}.aggregation.json").write_text(json.dumps({"sceneId": scene, "segGroups": seg_groups}))
    return folder


def test_scannet_scene_objects_overlap_and_unannotated(tmp_path: Path) -> None:
    # Segment 12 is claimed by two objects: the first listed (table) keeps it; segment 77 is in none.
    folder = _scannet_scene(
        tmp_path,
        "scene0000_00",
        [5, 5, 9, 9, 12, 12, 40, 77],
        [(1, "chair", [9]), (0, "table", [5, 12]), (2, "chair", [12, 40])],
    )
    label_map = {"table": 7}
    cloud = read_scannet_scene(folder, label_map=label_map)
    np.testing.assert_array_equal(cloud.fields["instance"], [0, 0, 1, 1, 0, 0, 2, -1])
    np.testing.assert_array_equal(cloud.fields["semantic"], [7, 7, 8, 8, 7, 7, 8, -1])
    assert label_map == {"table": 7, "chair": 8}
    assert cloud.fields["x"].dtype == np.float32 and "alpha" in cloud.fields
    np.testing.assert_allclose(cloud.colors[:, 0], 200 / 255)
    # The mesh path works too and gives the same labels.
    again = read_scannet_scene(folder / "scene0000_00_vh_clean_2.ply", label_map=label_map)
    np.testing.assert_array_equal(again.fields["instance"], cloud.fields["instance"])


def test_scannet_errors(tmp_path: Path) -> None:
    folder = _scannet_scene(tmp_path, "scene0001_00", [1, 1, 2], [(0, "wall", [1])])
    (folder / "scene0001_00_vh_clean_2.0.010000.segs.json").write_text(json.dumps({"segIndices": [1, 2]}))
    with pytest.raises(InputError, match="2 segIndices for 3 mesh vertices"):
        read_scannet_scene(folder)
    (folder / "scene0001_00_vh_clean_2.0.010000.segs.json").write_text(json.dumps({"segIndices": [1, 1, 2]}))
    (folder / "scene0001_00.aggregation.json").write_text(json.dumps({"segGroups": [{"objectId": 0}]}))
    with pytest.raises(InputError, match="needs objectId, label and a list of segments"):
        read_scannet_scene(folder)
    (folder / "scene0001_00.aggregation.json").unlink()
    with pytest.raises(InputError, match=r"aggregation.json: missing"):
        read_scannet_scene(folder)


# ---------------------------------------------------------------------------------- SemanticKITTI

# Velodyne -> camera as in KITTI (x_cam = -y_velo, y_cam = -z_velo, z_cam = x_velo) plus an offset.
_TR = np.array([[0, -1, 0, 0.01], [0, 0, -1, -0.07], [1, 0, 0, -0.27], [0, 0, 0, 1]], float)


def _pose(i: int) -> np.ndarray:
    """Camera pose of scan i: driving forward (camera z) with a slight yaw (about camera y)."""
    a = 0.05 * i
    pose = np.eye(4)
    pose[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    pose[:3, 3] = [0.3 * i, 0.0, 2.0 * i]
    return pose


def _grid(x0: float, y0: float, nx: int, ny: int, v: float = 0.3) -> np.ndarray:
    """One point near the centre of each voxel of an nx-by-ny patch at z = -1.5."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    jitter = np.random.default_rng(nx * 100 + ny).uniform(-0.03, 0.03, (i.size, 2))
    return np.column_stack(
        [x0 + v * i.ravel() + jitter[:, 0], y0 + v * j.ravel() + jitter[:, 1], np.full(i.size, -1.5)]
    )


def _label(semantic: int, instance: int, n: int) -> np.ndarray:
    return np.full(n, (instance << 16) | semantic, np.uint32)


@pytest.fixture
def kitti_sequence(tmp_path: Path) -> tuple[Path, dict]:
    """Sequence 08 with 3 scans; scans 1-2 (in the velodyne frame of scan 1) hold every case."""
    seq = tmp_path / "dataset" / "sequences" / "08"
    (seq / "velodyne").mkdir(parents=True)
    (seq / "labels").mkdir()
    road = _grid(0.0, 0.0, 12, 12)  # 144 voxels, split over both scans: one component
    half = road[:, 0] < 1.7
    parts = {  # tag -> (points in the frame of scan 1, label)
        1: [
            ("car5", np.array([[5.0, 5.0, 0.0], [5.2, 5.0, 0.0]]), (10, 5)),
            ("road", road[half], (40, 0)),
            ("building_small", _grid(9.0, 0.0, 3, 3), (50, 0)),  # 9 voxels
            ("person5", np.array([[6.0, -4.0, 0.0]]), (30, 5)),
        ],
        2: [
            ("road", road[~half], (40, 0)),
            ("car5", np.array([[5.4, 5.0, 0.0]]), (10, 5)),
            ("veg51", np.vstack([_grid(0.0, 3.6, 5, 10), [[1.5, 3.6, -1.5]]]), (70, 0)),  # touches road
            ("terrain50", _grid(-9.0, 0.0, 5, 10), (72, 0)),  # exactly 50 voxels: not > 50
            ("road_far", _grid(-20.0, 0.0, 2, 2), (40, 0)),  # road class, but disconnected and small
            ("car7", np.array([[7.0, 7.0, 0.0]]), (10, 7)),
            ("moving", np.array([[8.0, 8.0, 0.0]]), (252, 9)),
        ],
        0: [("unread", np.array([[1.0, 1.0, 1.0]]), (10, 3))],
    }
    calib = "P0: " + " ".join(["0"] * 12) + "\nTr: " + " ".join(f"{v:.6e}" for v in _TR[:3].ravel()) + "\n"
    (seq / "calib.txt").write_text(calib)
    (seq / "poses.txt").write_text("\n".join(" ".join(f"{v:.9e}" for v in _pose(i)[:3].ravel()) for i in range(3)))
    world = {}
    for i, items in parts.items():
        # Scan i's raw coordinates p satisfy world = inv(Tr) inv(P1) Pi Tr p.
        to_world = np.linalg.inv(_TR) @ np.linalg.inv(_pose(1)) @ _pose(i) @ _TR
        pts = np.vstack([p for _, p, _ in items])
        raw = (pts - to_world[:3, 3]) @ np.linalg.inv(to_world[:3, :3]).T
        remission = np.linspace(-0.2, 1.2, len(pts))
        np.column_stack([raw, remission]).astype(np.float32).tofile(seq / "velodyne" / f"{i:06d}.bin")
        np.concatenate([_label(s, k, len(p)) for _, p, (s, k) in items]).tofile(seq / "labels" / f"{i:06d}.label")
        world[i] = (items, pts, remission)
    return seq, world


def test_kitti_merge_things_stuff_and_moving(kitti_sequence: tuple[Path, dict]) -> None:
    seq, world = kitti_sequence
    cloud = read_kitti_sequence(seq, 1, 2)
    tags = [t for i in (1, 2) for t, p, _ in world[i][0] for _ in range(len(p)) if t != "moving"]
    expected_ids = {"car5": 0, "road": 1, "person5": 2, "veg51": 3, "car7": 4}
    np.testing.assert_array_equal(cloud.fields["instance"], [expected_ids.get(t, -1) for t in tags])
    assert cloud.fields["instance"].dtype == np.int32
    sem = {
        "car5": 10,
        "road": 40,
        "building_small": 50,
        "person5": 30,
        "veg51": 70,
        "terrain50": 72,
        "road_far": 40,
        "car7": 10,
    }
    np.testing.assert_array_equal(cloud.fields["semantic"], [sem[t] for t in tags])
    # Poses and calibration put every scan back where it was made; the moving point is gone.
    expected_xyz = np.vstack([world[1][1], world[2][1][:-1]])
    np.testing.assert_allclose(cloud.xyz, expected_xyz, atol=1e-4)
    remission = np.concatenate([world[1][2], world[2][2][:-1]])
    np.testing.assert_allclose(cloud.intensity, np.clip(remission, 0, 1), atol=1e-6)
    assert cloud.colors is None


def test_kitti_without_poses_keeps_scan_frames(kitti_sequence: tuple[Path, dict]) -> None:
    seq, _ = kitti_sequence
    cloud = read_kitti_sequence(seq, 2, 1, poses=False)
    raw = np.fromfile(seq / "velodyne" / "000002.bin", np.float32).reshape(-1, 4)
    np.testing.assert_array_equal(cloud.xyz, raw[:-1, :3].astype(np.float64))
    # A single scan has only half the road: 72 voxels, still one component.
    np.testing.assert_array_equal(cloud.fields["instance"][:72], 0)


def test_kitti_errors(kitti_sequence: tuple[Path, dict]) -> None:
    seq, _ = kitti_sequence
    with pytest.raises(InputError, match="000003.bin: missing"):
        read_kitti_sequence(seq, 2, 2, poses=False)
    with pytest.raises(InputError, match="3 poses, scan 3 needs one"):
        read_kitti_sequence(seq, 2, 2)
    (seq / "labels" / "000001.label").write_bytes(b"\0" * 8)
    with pytest.raises(InputError, match="2 labels for"):
        read_kitti_sequence(seq, 1, 1)


# ------------------------------------------------------------------------------------ iter_scans


def test_iter_scans_detects_s3dis_scannet_kitti(
    tmp_path: Path, s3dis_area: Path, kitti_sequence: tuple[Path, dict]
) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the damaged S3DIS file
        assert [n for n, _ in iter_scans(s3dis_area)] == ["Area_1/hallway_2", "Area_1/office_1"]
        assert [n for n, _ in iter_scans(s3dis_area / "hallway_2")] == ["Area_1/hallway_2"]

    scans = tmp_path / "scans"
    _scannet_scene(scans, "scene0002_00", [1, 2], [(0, "door", [1]), (1, "bed", [2])])
    _scannet_scene(scans, "scene0003_00", [1, 2], [(0, "bed", [2])])
    found = dict(iter_scans(scans))
    assert list(found) == ["scene0002_00", "scene0003_00"]
    np.testing.assert_array_equal(found["scene0003_00"].fields["semantic"], [-1, 1])  # bed: same id in both

    seq, _ = kitti_sequence
    (seq.parent / "11" / "velodyne").mkdir(parents=True)  # test split: no labels
    with pytest.warns(UserWarning, match="without labels: 11"):
        windows = [(n, len(c)) for n, c in iter_scans(seq.parents[1], kitti_scans=2, kitti_step=1)]
    assert [n for n, _ in windows] == ["08/000000", "08/000001"]
    assert windows[1][1] == len(read_kitti_sequence(seq, 1, 2))


def test_iter_scans_unrecognised_layout(tmp_path: Path) -> None:
    (tmp_path / "notes.dat").write_text("x")
    with pytest.raises(InputError, match="looked for S3DIS Annotations/, ScanNet"):
        list(iter_scans(tmp_path))
    with pytest.raises(InputError, match="no file matches"):
        list(iter_scans(tmp_path / "*.ply"))


# ------------------------------------------------------------------------------ labelled files


def _write_labelled_ply(path: Path, labels: np.ndarray, name: str) -> None:
    vertex = np.zeros(len(labels), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), (name, labels.dtype.str)])
    vertex["x"] = np.arange(len(labels))
    vertex[name] = labels
    PlyData([PlyElement.describe(vertex, "vertex")]).write(str(path))


@pytest.fixture
def io_read():
    io = pytest.importorskip("lrgseg.io")
    if not hasattr(io, "read"):
        pytest.skip("lrgseg.io.read is not written yet")
    return io.read


def test_read_labelled_field_and_errors(tmp_path: Path, io_read) -> None:
    path = tmp_path / "scan.ply"
    _write_labelled_ply(path, np.array([3, 3, -1, 10007], np.int16), "ClusterID")
    cloud = read_labelled(path, field="ClusterID")
    assert cloud.fields["instance"].dtype == np.int32
    np.testing.assert_array_equal(cloud.fields["instance"], [3, 3, -1, 10007])
    assert cloud.fields["ClusterID"].dtype == np.int16  # the file's own field is left as read
    with pytest.raises(InputError, match="no field 'instance'"):
        read_labelled(path)
    floats = tmp_path / "floats.ply"
    _write_labelled_ply(floats, np.array([0.0, 1.5], np.float32), "instance")
    with pytest.raises(InputError, match="non-integer"):
        read_labelled(floats)
    huge = tmp_path / "huge.ply"
    _write_labelled_ply(huge, np.array([0, 2**32 - 1], np.uint32), "instance")
    with pytest.raises(InputError, match="beyond the int32 range"):
        read_labelled(huge)
    assert [n for n, _ in iter_scans(tmp_path / "scan.*", field="ClusterID")] == ["scan.ply"]
    with pytest.raises(InputError, match="floats.ply: field 'instance' has non-integer"):
        list(iter_scans(tmp_path))  # a folder of labelled files, read in name order


def test_read_labelled_text_columns(tmp_path: Path, io_read) -> None:
    path = tmp_path / "room.txt"
    path.write_text("0 0 0 10 20 30 4\n1 0 0 10 20 30 4\n0 1 0 10 20 30 -1\n")
    cloud = read_labelled(path, columns="x,y,z,r,g,b,instance")
    np.testing.assert_array_equal(cloud.fields["instance"], [4, 4, -1])
    assert cloud.fields["instance"].dtype == np.int32 and cloud.colors is not None


def test_a_declared_no_data_is_no_instance_for_training_as_for_evaluate(shared_data: Path) -> None:
    """lidR's treeID declares no_data (the points of no tree): read as -1, not refused as too large."""
    cloud = read_labelled(shared_data / "las" / "MixedConifer.laz", field="treeID")
    ids = cloud.fields["instance"]
    assert ids.dtype == np.int32 and ids.min() == -1 and (ids == -1).sum() > 0 and ids.max() < 10_000
