"""--model auto: which network and settings a scan's own signature picks, and that every front end honours it."""

from __future__ import annotations

import numpy as np
import plyfile
import pytest
from conftest import run
from test_engine import boxes_on_floor

from lrgseg import io
from lrgseg.cloud import PointCloud
from lrgseg.pipeline import Segmenter
from lrgseg.profiles import cloud_profile, density_variation, scan_profile


def _box(metres: float) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(3), np.array([metres, metres / 2, 1.0])


def test_the_extent_in_metres_and_the_density_decide() -> None:
    close = scan_profile(*_box(1.2), unit=None)
    assert close.kind == "close-range" and dict(close.settings) == {"model": "rgbd"} and "1.2 m across" in close.reason
    feet = scan_profile(
        np.zeros(3), np.array([1200.0, 600.0, 1.0]), unit="foot"
    )  # the rule reads metres; the message gives both
    assert feet.kind == "outdoor" and "1,200 ft = 366 m across" in feet.reason
    reconstructed = scan_profile(*_box(7.0), unit=None, density_cv=0.5)
    assert dict(reconstructed.settings) == {"model": "rooms", "merge_planes": True}
    assert reconstructed.min_voxel == pytest.approx(0.1)
    laser = scan_profile(*_box(7.0), unit=None, density_cv=1.8)
    assert dict(laser.settings) == {"merge_planes": True, "align_walls": True} and laser.min_voxel == pytest.approx(0.1)
    assert scan_profile(*_box(7.0), unit=None).settings == laser.settings  # density unknown: taken as uneven
    outdoor = scan_profile(*_box(300.0), unit=None)
    assert outdoor.kind == "outdoor" and outdoor.settings == () and outdoor.min_voxel is None
    assert "300 m across if its unstated unit is metres" in outdoor.reason  # a table-top in mm would read so
    assert "unstated" not in scan_profile(*_box(300.0), unit="metre").reason
    # a 30 ft room is 9.1 m: a room, and its voxel is 0.1 m in feet
    feet = scan_profile(*_box(30.0), unit="foot")
    assert feet.kind == "room" and feet.min_voxel == pytest.approx(0.1 / 0.3048) and "9.14 m" in feet.reason
    assert scan_profile(*_box(30.0), unit=None).kind == "outdoor"  # 30 m


def test_density_variation_tells_an_even_sample_from_a_laser_scan() -> None:
    rng = np.random.default_rng(0)
    even = np.c_[rng.random((40_000, 2)) * 4, np.zeros(40_000)]  # a 4 m floor sampled evenly
    station = np.c_[rng.normal(0, 0.6, (40_000, 2)), np.zeros(40_000)]  # dense near the scanner, sparse far off
    assert density_variation(even, 0.05) < 1.0 < density_variation(station, 0.05)
    assert dict(cloud_profile(even * [2, 2, 1], unit=None).settings)["model"] == "rooms"


def test_auto_fills_only_what_the_user_left_automatic() -> None:
    cloud = boxes_on_floor()  # 2 m across
    auto = Segmenter(voxel_size=0.05)
    assert auto.options.model == "auto" and auto.options.automatic
    picked = auto.for_cloud(cloud)
    assert picked.options.model == "rgbd" and picked.profile.kind == "close-range"
    room = PointCloud.from_arrays(cloud.xyz * 4)  # 8 m across: a room of uneven density
    chosen = Segmenter(merge_planes=False).for_cloud(room)
    assert chosen.options.merge_planes is False and chosen.profile.kind == "room"  # the user's word stands
    named = Segmenter(model="default", voxel_size=0.05)
    assert named.for_cloud(room) is named and named.normals_k == 0 and not named.options.merge_planes
    assert np.array_equal(auto.segment(cloud), picked.segment(cloud))
    with pytest.raises(Exception, match="picks a network per scan"):
        auto.prepare(cloud)


def test_room_scans_grow_at_the_room_voxel_unless_one_is_given() -> None:
    room = PointCloud.from_arrays(boxes_on_floor().xyz * 4)
    picked = Segmenter().for_cloud(room)
    assert picked.voxel_size_for("room", lambda: room.xyz) == pytest.approx(0.1)
    assert Segmenter(voxel_size=0.05).for_cloud(room).voxel_size_for("room", lambda: room.xyz) == 0.05


def test_segment_says_what_auto_picked_and_records_the_network(tmp_path, capsys) -> None:
    cloud = boxes_on_floor()
    colours = np.random.default_rng(1).random((len(cloud), 3))
    io.write(PointCloud.from_arrays(cloud.xyz, colors=colours), tmp_path / "scan.ply")
    code, _, err = run(capsys, "segment", tmp_path / "scan.ply", "-o", tmp_path / "out.ply", "--voxel-size", "0.05")
    assert code == 0 and "model auto: a close-range scan (2 m across): rgbd" in err
    assert '"network":"rgbd"' in plyfile.PlyData.read(tmp_path / "out.ply").comments[-1]


def test_the_automatic_switches_can_be_turned_off_on_the_command_line(tmp_path, capsys, monkeypatch) -> None:
    seen = []
    monkeypatch.setattr(
        Segmenter, "segment", lambda self, cloud, **_: seen.append(self.options) or np.zeros(len(cloud), np.int32)
    )
    io.write(boxes_on_floor(), tmp_path / "scan.ply")
    for flags, expected in [([], None), (["--merge-planes"], True), (["--no-merge-planes"], False)]:
        code, _, _ = run(capsys, "segment", tmp_path / "scan.ply", "-o", tmp_path / "out.ply", "-f", "-q", *flags)
        assert code == 0 and seen[-1].merge_planes is expected


def _walls(yaw_degrees: float, n: int = 40_000) -> np.ndarray:
    """A 6 x 4 m room's four walls and floor, noisy by a few millimetres, turned by ``yaw_degrees``."""
    rng = np.random.default_rng(3)
    u, v = rng.random(n), rng.random(n) * 2.5
    side = rng.integers(0, 5, n)
    xyz = np.select(
        [side[:, None] == k for k in range(5)],
        [np.c_[u * 6, 0 * u, v], np.c_[u * 6, 0 * u + 4, v], np.c_[0 * u, u * 4, v], np.c_[0 * u + 6, u * 4, v]]
        + [np.c_[u * 6, rng.random(n) * 4, 0 * u]],
    )
    xyz += rng.normal(0, 0.003, xyz.shape)
    a = np.radians(yaw_degrees)
    return xyz @ np.array([[np.cos(a), np.sin(a), 0], [-np.sin(a), np.cos(a), 0], [0, 0, 1]]) + [500.0, 200.0, 3.0]


@pytest.mark.parametrize("yaw", [-40.0, 12.5, 33.0])
def test_a_turned_room_is_turned_back_onto_the_grid(yaw: float) -> None:
    """The walls' direction is found to a fraction of a degree, and a room segmenter thins the scan with
    its walls along the grid (each wall one layer of voxels) while every point keeps its place."""
    from lrgseg.core.features import wall_yaw

    xyz = _walls(yaw)
    assert np.degrees(wall_yaw(xyz)) == pytest.approx(yaw, abs=0.3)
    assert wall_yaw(_walls(0.5)) == 0.0  # already on the grid: left as it is
    ball = np.random.default_rng(0).normal(size=(20_000, 3))
    assert wall_yaw(ball / np.linalg.norm(ball, axis=1)[:, None]) == 0.0  # no walls
    cloud = PointCloud.from_arrays(xyz)
    room = Segmenter(model="default", align_walls=True, voxel_size=0.1)
    scan = room.prepare(cloud).scan
    walls = np.abs(scan.normals[:, 2]) < 0.5
    assert np.median(np.abs(scan.normals[walls, :2]).max(axis=1)) > 0.999  # normals along x or y
    plain = Segmenter(model="default", voxel_size=0.1).prepare(cloud).scan
    assert np.median(np.abs(plain.normals[np.abs(plain.normals[:, 2]) < 0.5, :2]).max(axis=1)) < 0.99
    tile = room.prepare(cloud, origin=cloud.origin).scan  # tiles keep the whole cloud's grid: not turned
    assert np.allclose(tile.points, plain.points)
    assert Segmenter(voxel_size=0.1).for_cloud(cloud).options.align_walls is None  # evenly sampled: not a laser scan
