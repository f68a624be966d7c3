"""Every script in examples/ runs end to end on small inputs, as a user would run it."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import laspy
import numpy as np
import pytest

from lrgseg import io as lio
from lrgseg.cloud import PointCloud
from lrgseg.synth import generate_scene

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SAMPLE = EXAMPLES / "sample_tabletop.ply"
# A classical method on a few hundred voxels per scan keeps every example to seconds and independent of
# the bundled network; test_open3d_filter.py and test_plugins.py also run the network when it is installed.
FAST = ["--voxel-size", "0.03", "--method", "smoothness"]


def run(script: str, *args: object, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(EXAMPLES / script), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


@pytest.fixture(scope="module")
def small_sample(tmp_path_factory) -> Path:
    """The quickstart sample's recipe at a coarser voxel: ~3k points with colour and ``gt_instance``."""
    path = tmp_path_factory.mktemp("examples") / "small.ply"
    proc = run("make_sample.py", "-o", path, "--voxel", "0.02")
    assert proc.returncode == 0, proc.stderr
    return path


def test_sample_is_small_and_regenerates_identically(tmp_path):
    assert SAMPLE.stat().st_size < 2_000_000
    proc = run("make_sample.py", "-o", tmp_path / "again.ply")
    assert proc.returncode == 0, proc.stderr
    shipped, again = lio.read(SAMPLE), lio.read(tmp_path / "again.ply")
    assert 10_000 <= len(shipped) <= 40_000, "the quickstart sample should stay a small scan"
    assert shipped.colors is not None and shipped.fields["gt_instance"].dtype == np.int32
    assert len(again) == len(shipped), "synthetic generator changed: rerun python examples/make_sample.py"
    np.testing.assert_array_equal(again.fields["gt_instance"], shipped.fields["gt_instance"])
    np.testing.assert_allclose(again.xyz, shipped.xyz, atol=1e-9)


def test_segment_las_folder(tmp_path):
    tiles = tmp_path / "tiles"
    tiles.mkdir()
    for k, name in enumerate(("a.las", "b.laz")):
        scene = generate_scene("room", 20 + k, color=True, points_scale=0.02)
        lio.write(PointCloud.from_arrays(scene.xyz + [431000.0, 4582000.0, 10.0], colors=scene.colors), tiles / name)
    out = tmp_path / "labelled"
    proc = run("segment_las_folder.py", tiles, "-o", out, "--voxel-size", "0.3", "--method", "smoothness")
    assert proc.returncode == 0, proc.stderr
    for name in ("a.las", "b.laz"):
        src, dst = laspy.read(tiles / name), laspy.read(out / name)
        np.testing.assert_array_equal(dst.X, src.X)  # raw integer coordinates untouched
        labels = np.asarray(dst["ClusterID"])
        assert labels.dtype == np.int32 and len(labels) == len(src.points)
        assert len(np.unique(labels[labels >= 0])) > 1
        assert f"{out / name}: {len(src.points)} points" in proc.stdout
    again = run("segment_las_folder.py", tiles, "-o", out)
    assert again.returncode == 2 and "exists" in again.stderr


def test_open3d_renderer_path(small_sample, tmp_path):
    """Where Open3D's offscreen renderer starts (EGL or Vulkan, as .ci/run installs), the picture comes
    from it; elsewhere the example says so in one line and exits 1."""
    pytest.importorskip("open3d")
    png = tmp_path / "open3d.png"
    proc = run("open3d_segment_and_view.py", small_sample, "-o", png, *FAST, "--renderer", "open3d", "--size", 320, 240)
    if proc.returncode == 1 and "offscreen rendering failed" in proc.stderr:
        pytest.skip(f"no Open3D renderer here: {proc.stderr.strip().splitlines()[-1]}")
    assert proc.returncode == 0, proc.stderr
    import matplotlib.image

    image = matplotlib.image.imread(png)
    assert image.shape[:2] == (240, 320) and np.ptp(image[..., :3]) > 0.3


def test_open3d_segment_and_view(small_sample, tmp_path):
    o3d = pytest.importorskip("open3d")
    png, labelled = tmp_path / "view.png", tmp_path / "labelled.ply"
    proc = run(
        "open3d_segment_and_view.py",
        small_sample,
        "-o",
        png,
        "--labels-out",
        labelled,
        *FAST,
        "--gt-field",
        "gt_instance",
        "--size",
        320,
        240,
    )
    assert proc.returncode == 0, proc.stderr
    import matplotlib.image

    image = matplotlib.image.imread(png)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert np.ptp(image[..., :3]) > 0.5  # something was drawn on the white background
    tpcd = o3d.t.io.read_point_cloud(str(labelled))
    labels = tpcd.point["instance"].numpy().ravel()
    assert labels.dtype == np.int32 and len(labels) == len(lio.read(small_sample))
    np.testing.assert_array_equal(
        tpcd.point["gt_instance"].numpy().ravel(), lio.read(small_sample).fields["gt_instance"]
    )


def test_evaluate_against_ground_truth(small_sample, tmp_path):
    table = tmp_path / "scores.csv"
    proc = run("evaluate_against_ground_truth.py", small_sample, "--gt-field", "gt_instance", *FAST, "--csv", table)
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader(table.open()))
    assert [r["scan"] for r in rows] == ["small", "mean"]
    for key in ("nmi", "ami", "ari", "prc", "rcl", "miou"):
        assert 0.0 <= float(rows[0][key]) <= 1.0
    assert int(rows[0]["gt_instances"]) == len(np.unique(lio.read(small_sample).fields["gt_instance"]))
    assert "NMI" in proc.stdout.upper() and "mean" in proc.stdout

    missing = run("evaluate_against_ground_truth.py", small_sample, "--gt-field", "nope")
    assert missing.returncode == 2 and "no field 'nope'" in missing.stderr


def test_train_on_your_scans(tmp_path):
    scans = tmp_path / "scans"
    scans.mkdir()
    for seed in (1, 2, 3):
        assert run("make_sample.py", "-o", scans / f"s{seed}.ply", "--voxel", "0.02", "--seed", seed).returncode == 0
    new_scan = tmp_path / "new.ply"
    (scans / "s3.ply").rename(new_scan)
    out = tmp_path / "run"
    proc = run(
        "train_on_your_scans.py",
        scans,
        "--field",
        "gt_instance",
        "--voxel-size",
        "0.03",
        "--epochs",
        1,
        "--max-samples-per-scene",
        100,
        "--device",
        "cpu",
        "-o",
        out,
        "--try-on",
        new_scan,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    assert (out / "model.pt").is_file() and (out / "config.json").is_file()
    assert len((out / "log.jsonl").read_text().splitlines()) == 1
    labels = lio.read(tmp_path / "new.lrgseg.ply").fields["instance"]
    assert labels.dtype == np.int32 and len(labels) == len(lio.read(new_scan))
