"""Synthetic scene generator: determinism, label contract, plausible geometry, attribute options.

Scenes are generated with ``points_scale`` well below 1 so the whole file runs in a few seconds.
"""

import numpy as np
import pytest

from lrgseg.synth import SCENE_KINDS, SEMANTIC_CLASSES, generate_scene

SMALL = {"tabletop": 0.3, "clutter": 0.3, "room": 0.1, "scannet": 0.1, "outdoor": 0.05}
FEW_FRAMES = {"scannet": {"n_frames": 12}}  # the camera's frames dominate its time


def small(kind: str, seed: int, **kw):
    return generate_scene(kind, seed, points_scale=SMALL[kind], **{**FEW_FRAMES.get(kind, {}), **kw})


@pytest.mark.parametrize("kind", SCENE_KINDS)
def test_same_seed_same_scene_other_seed_other_scene(kind):
    a, b, c = small(kind, 3), small(kind, 3), small(kind, 4)
    assert np.array_equal(a.xyz, b.xyz)
    assert np.array_equal(a.fields["instance"], b.fields["instance"])
    assert (a.colors is None) == (b.colors is None)
    if a.colors is not None:
        assert np.array_equal(a.colors, b.colors)
    assert len(a) != len(c) or not np.array_equal(a.xyz, c.xyz)


@pytest.mark.parametrize("kind", [k for k in SCENE_KINDS if k != "scannet"])
@pytest.mark.parametrize("seed", [0, 1])
def test_labels_are_contiguous_and_every_point_is_labelled(kind, seed):
    cloud = small(kind, seed)
    inst, sem = cloud.fields["instance"], cloud.fields["semantic"]
    assert inst.dtype == np.int32 and sem.dtype == np.int32
    assert len(inst) == len(sem) == len(cloud) > 1000
    k = int(inst.max()) + 1
    assert inst.min() == 0 and np.all(np.bincount(inst, minlength=k) > 0)
    assert k >= 2
    assert set(np.unique(sem).tolist()) <= set(SEMANTIC_CLASSES)
    # one semantic class per instance
    pairs = np.unique(np.column_stack([inst, sem]), axis=0)
    assert len(pairs) == k
    assert cloud.xyz.dtype == np.float64 and np.isfinite(cloud.xyz).all()


def test_tabletop_looks_like_a_kinect_view():
    cloud = small("tabletop", 5, n_objects=6)
    z = cloud.xyz[:, 2]  # camera frame: depth ahead of the camera
    assert z.min() > 0.4 and z.max() < 3.6
    sem = cloud.fields["semantic"]
    assert (sem == 7).mean() > 0.3  # most of the view is the table
    world = small("tabletop", 5, n_objects=6, frame="world")
    table_z = world.xyz[world.fields["semantic"] == 7, 2]
    assert abs(np.median(table_z)) < 0.01  # table top at z = 0, up to depth noise


def test_clutter_crowds_the_table_with_flat_objects_side_by_side():
    """``clutter`` is the table-top camera with more objects, many of them flat (books, lids)."""
    from lrgseg.synth.semantics import TABLE

    def objects(kind, seed):
        world = small(kind, seed, frame="world")
        inst, sem = world.fields["instance"], world.fields["semantic"]
        ids = [i for i in np.unique(inst) if sem[inst == i][0] not in (0, 2, TABLE)]  # not floor, wall, table
        tops = [np.percentile(world.xyz[inst == i, 2], 95) for i in ids]
        return len(ids), sum(t < 0.045 for t in tops)

    crowded = [objects("clutter", s) for s in range(6)]
    plain = [objects("tabletop", s) for s in range(6)]
    assert np.median([n for n, _ in crowded]) > np.median([n for n, _ in plain]) + 3
    assert sum(f for _, f in crowded) >= 6  # standing objects are at least 4 cm tall; flat ones are not
    assert sum(f for _, f in plain) <= 2  # (an object stacked on nothing flat never is)


def test_room_is_room_sized_with_z_up():
    cloud = small("room", 2)
    ext = np.ptp(cloud.xyz, axis=0)
    assert 3 < ext[0] < 11 and 3 < ext[1] < 11 and 2.5 < ext[2] < 3.8
    sem = cloud.fields["semantic"]
    floor = cloud.xyz[sem == 0, 2]
    ceiling = cloud.xyz[sem == 1, 2]
    assert abs(np.median(floor)) < 0.02 and np.median(ceiling) > 2.6


@pytest.mark.parametrize("sensor", ["mobile", "terrestrial", "airborne"])
def test_outdoor_sensors_and_offset(sensor):
    cloud = small("outdoor", 1, sensor=sensor, size=60.0, offset=(500000.0, 4000000.0, 100.0))
    xy = cloud.xyz[:, :2] - [500000.0, 4000000.0]
    assert xy.min() >= -1e-6 and xy.max() <= 60.0 + 1e-6
    assert (cloud.fields["semantic"] == 20).any()  # ground


def test_scannet_room_is_a_fused_mesh_sample_with_unannotated_points():
    pytest.importorskip("open3d")
    cloud = small("scannet", 0, n_frames=40)
    inst, sem = cloud.fields["instance"], cloud.fields["semantic"]
    assert len(cloud) == 5000 and cloud.colors is not None and cloud.intensity is None
    annotated = inst >= 0
    assert np.array_equal(annotated, sem >= 0)  # unannotated in both fields
    assert 0 < (~annotated).sum() < 0.5 * len(cloud)
    k = int(inst.max()) + 1
    assert k >= 5 and np.all(np.bincount(inst[annotated], minlength=k) > 0)
    assert len(np.unique(np.column_stack([inst, sem])[annotated], axis=0)) == k
    # z up, floor near 0, walls as several instances (piers are separate pieces)
    z = cloud.xyz[:, 2]
    assert np.median(z[sem == 0]) == pytest.approx(0.0, abs=0.05) and z.max() > 1.2
    assert len(np.unique(inst[sem == 2])) >= 2


def test_scannet_misregistration_fuses_the_same_room_apart():
    """A failed loop closure shifts the fusion of the later frames; the room and the camera stay."""
    pytest.importorskip("open3d")
    clean, apart = small("scannet", 0, n_frames=40), small("scannet", 0, n_frames=40, misregistration=0.12)
    assert np.array_equal(clean.xyz, small("scannet", 0, n_frames=40, misregistration=0.0).xyz)
    assert len(clean) == len(apart) and not np.array_equal(clean.xyz, apart.xyz)
    objects = set(np.unique(clean.fields["instance"])) & set(np.unique(apart.fields["instance"]))
    assert len(objects) >= 0.8 * len(np.unique(clean.fields["instance"]))  # the same objects filmed
    floor = apart.fields["semantic"] == 0
    assert np.median(apart.xyz[floor, 2]) == pytest.approx(0.0, abs=0.05)  # shifted across, not up


def test_rounded_box_is_hit_on_its_rounded_surface_with_its_normal():
    """Sphere tracing lands on the rounded box's surface (distance 0), inside the sharp box, never on
    the corners it cuts away, with unit normals facing the rays; a box with no rounding is untouched."""
    from lrgseg.synth.shapes import box

    rng = np.random.default_rng(0)
    half, r = np.array([0.5, 0.3, 0.2]), 0.1
    soft, sharp = box([1, 2, 0.5], half, 0.4, rounding=r), box([1, 2, 0.5], half, 0.4)
    origin = np.array([3.0, 3.5, 2.0])
    d = rng.uniform(-0.6, 0.6, (5000, 3)) + [1, 2, 0.5] - origin
    d /= np.linalg.norm(d, axis=1)[:, None]
    t, t_sharp = soft.intersect(origin, d, rng), sharp.intersect(origin, d, rng)
    hit = np.isfinite(t)
    assert 0.5 * np.isfinite(t_sharp).sum() < hit.sum() < np.isfinite(t_sharp).sum()
    assert np.all(t[hit] >= t_sharp[hit])
    p = origin + t[hit, None] * d[hit]
    local = np.abs((p - soft.center) @ soft.rot) - (half - r)
    distance = np.linalg.norm(np.maximum(local, 0), axis=1) + np.minimum(local.max(axis=1), 0) - r
    assert np.abs(distance).max() < 1e-4
    n = soft.normal(p, d[hit], rng)
    assert np.allclose(np.linalg.norm(n, axis=1), 1) and np.all((n * d[hit]).sum(axis=1) < 0)
    assert box([0, 0, 0], [0.1, 0.1, 0.02], rounding=0.5).rounding == pytest.approx(0.02)


def test_scannet_soft_furniture_changes_the_shapes_not_the_room():
    pytest.importorskip("open3d")
    boxes, soft = small("scannet", 3, n_frames=20), small("scannet", 3, n_frames=20, soft=1.0)
    assert np.array_equal(boxes.xyz, small("scannet", 3, n_frames=20, soft=0.0).xyz)
    assert len(boxes) == len(soft) and not np.array_equal(boxes.xyz, soft.xyz)
    assert set(np.unique(soft.fields["instance"])) == set(np.unique(boxes.fields["instance"]))


def test_scannet_without_open3d_is_one_clear_error(monkeypatch):
    import sys

    from lrgseg.errors import LrgsegError

    monkeypatch.setitem(sys.modules, "open3d", None)  # import open3d now raises ImportError
    with pytest.raises(LrgsegError, match=r"scene kind 'scannet' needs open3d.*lrgseg\[open3d\]"):
        generate_scene("scannet", 0)


def test_color_and_intensity_options_are_honoured():
    on = small("room", 0, color=True, intensity=True)
    assert on.colors is not None and on.colors.dtype == np.float32
    assert on.colors.min() >= 0 and on.colors.max() <= 1
    assert on.intensity is not None and 0 <= on.intensity.min() and on.intensity.max() <= 1
    off = small("outdoor", 0, color=False, intensity=False)
    assert off.colors is None and off.intensity is None
    seen = {small("outdoor", s).colors is not None for s in range(6)}
    assert seen == {True, False}  # None = random per seed


def test_noise_option_scales_sensor_noise():
    exact = small("tabletop", 8, noise=0.0, frame="world")
    noisy = small("tabletop", 8, noise=3.0, frame="world")
    # median distance of table points from the table top plane z = 0 (its edges are a few points)
    spread = [np.median(np.abs(c.xyz[c.fields["semantic"] == 7, 2])) for c in (exact, noisy)]
    assert spread[0] < 1e-9 and spread[1] > 1e-3


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="unknown scene kind"):
        generate_scene("forest", 0)
    with pytest.raises(ValueError):
        generate_scene("outdoor", 0, sensor="satellite")


def test_outdoor_scenes_written_as_las_are_classified(tmp_path, capsys):
    """``lrgseg synth outdoor --format laz``: the ASPRS classes a LiDAR provider would give (so the
    ground becomes one instance by default); the PLY keeps its fields only."""
    import laspy
    from conftest import run

    from lrgseg.synth.semantics import BUILDING, CAR, GROUND, LOW_VEGETATION, TREE, asprs_classification

    codes = np.array([GROUND, BUILDING, TREE, CAR, LOW_VEGETATION])
    assert asprs_classification(codes).tolist() == [2, 6, 5, 1, 3]
    for fmt in ("laz", "ply"):
        code, out, err = run(capsys, "synth", "outdoor", tmp_path, "--seeds", "3", "--format", fmt, "-q")
        assert code == 0 and out == "", err  # -q: nothing listed
    las = laspy.read(tmp_path / "outdoor_0003.laz")
    assert np.array_equal(np.asarray(las.classification), asprs_classification(np.asarray(las["semantic"])))
    assert (np.asarray(las.classification) == 2).any()
    from lrgseg import io

    assert "classification" not in io.read(tmp_path / "outdoor_0003.ply").fields


def test_synth_refuses_a_file_where_its_folder_would_be(tmp_path, capsys):
    from conftest import one_error_line, run

    (tmp_path / "afile").write_text("x")
    for target, message in (
        ("afile", "afile: is a file, not a folder"),
        ("afile/sub", "cannot make the output folder"),
    ):
        code, _, err = run(capsys, "synth", "tabletop", tmp_path / target, "--seeds", "1", "-q")
        assert code == 2 and message in one_error_line(err), err
