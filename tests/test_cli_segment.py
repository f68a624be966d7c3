"""``lrgseg segment``: option checks first, output naming, refusals, batches, the api call contract."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import laspy
import numpy as np
import plyfile
import pytest
from conftest import make_las, make_ply, one_error_line, run, sha256

from lrgseg import io
from lrgseg.grow.models import bundled_model_path
from lrgseg.pipeline import Segmenter, SegmentOptions


@pytest.fixture
def fake_segment(monkeypatch: pytest.MonkeyPatch) -> list[dict]:
    """Replace ``Segmenter.segment`` by a split at the mean x; returns each call's options and progress flag."""
    calls: list[dict] = []

    def segment(self, cloud, colors=None, *, truth_field=None, progress=False):
        calls.append({**dataclasses.asdict(self.options), "progress": progress})
        if not cloud.finite_mask().all():
            warnings.warn(f"{cloud.path.name}: non-finite points labelled -1", stacklevel=2)
        labels = (cloud.xyz[:, 0] > np.nanmean(cloud.xyz[:, 0])).astype(np.int32)
        labels[~cloud.finite_mask()] = -1
        return labels

    monkeypatch.setattr(Segmenter, "segment", segment)
    return calls


def test_default_output_and_api_arguments(tmp_path: Path, capsys, fake_segment: list[dict]) -> None:
    src = make_las(tmp_path / "tile.laz", point_format=7)
    before = sha256(src)
    code, _, err = run(
        capsys,
        "segment",
        src,
        "--voxel-size",
        "0.05",
        "--search",
        "beam-ml",
        "--device",
        "cpu",
        "--seed",
        "7",
        "--quiet",
    )
    assert code == 0 and err == ""
    given = SegmentOptions(voxel_size=0.05, search="beam-ml", device="cpu", seed=7)
    expected = Segmenter(given).for_cloud(io.read(src)).options  # model auto: the profile's pick
    assert expected.model != "auto" and fake_segment == [{**dataclasses.asdict(expected), "progress": False}]
    x = io.read(src).xyz[:, 0]
    out = laspy.read(tmp_path / "tile.lrgseg.laz")
    assert np.array_equal(np.asarray(out["instance"]), (x > x.mean()).astype(np.int32))
    assert sha256(src) == before


def test_fill_in_and_join_sizes_reach_the_api(tmp_path: Path, capsys, fake_segment: list[dict]) -> None:
    src = make_las(tmp_path / "tile.laz", point_format=7)
    code, _, _ = run(capsys, "segment", src, "--min-points", "25", "--join-min-points", "0", "--quiet")
    assert code == 0 and (fake_segment[0]["min_points"], fake_segment[0]["join_min_points"]) == (25, 0)


def test_every_segment_option_is_a_flag(tmp_path: Path, capsys, fake_segment: list[dict]) -> None:
    """A SegmentOptions field is a flag of segment (and bench) without any CLI code of its own."""
    src = make_ply(tmp_path / "scan.ply")
    code, _, _ = run(capsys, "segment", src, "--search", "beam-np", "--beam-width", "5", "--restarts", "4", "-q")
    assert code == 0 and (fake_segment[0]["beam_width"], fake_segment[0]["restarts"]) == (5, 4)
    code, _, err = run(capsys, "segment", src, "--restarts", "0", "-q", "--force")
    assert code == 2 and "--restarts 0: must be a whole number, 1 or more" in one_error_line(err)


def test_a_bundled_network_by_name(tmp_path: Path, capsys, fake_segment: list[dict]) -> None:
    src = make_ply(tmp_path / "scan.ply")
    code, _, err = run(capsys, "segment", src, "--model", "rgbd", "-q")
    assert code == 0, err
    assert str(fake_segment[0]["model"]) == "rgbd"


def test_progress_messages_and_field_name(tmp_path: Path, capsys, fake_segment: list[dict]) -> None:
    src = make_ply(tmp_path / "scan.ply")
    code, _, err = run(capsys, "segment", src, "--field", "ClusterID")
    assert code == 0 and fake_segment[0]["progress"] is True
    assert "[1/1]" in err and "scan.lrgseg.ply" in err and "2 instances" in err
    vertex = plyfile.PlyData.read(str(tmp_path / "scan.lrgseg.ply"))["vertex"]
    assert vertex.ply_property("ClusterID").val_dtype == "i4"


def test_copc_output_name_and_warning(tmp_path: Path, capsys, fake_segment: list[dict], shared_data: Path) -> None:
    src = tmp_path / "simple.copc.laz"
    src.write_bytes((shared_data / "las" / "simple.copc.laz").read_bytes())
    code, _, err = run(capsys, "segment", src, "-q")
    assert code == 0 and "lrgseg: warning:" in err and "written as plain LAZ" in err
    assert (tmp_path / "simple.lrgseg.laz").is_file()


def test_several_inputs_into_a_folder(tmp_path: Path, capsys, fake_segment: list[dict]) -> None:
    inputs = [make_las(tmp_path / "a.las", point_format=6), make_ply(tmp_path / "b.ply", encoding="ascii")]
    (tmp_path / "c.txt").write_text("0 0 0\n1 0 0\n5 0 0\n6 0 0\n")
    inputs.append(tmp_path / "c.txt")
    code, _, err = run(capsys, "segment", *inputs, "-o", tmp_path / "results", "-q", "--workers", "1")
    assert code == 0 and err == ""
    # provenance: in the LAS and PLY files, in a sidecar beside the text file
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == ["a.las", "b.ply", "c.txt", "c.txt.json"]
    assert (tmp_path / "results" / "c.txt").read_text() == "# x y z instance\n0 0 0 0\n1 0 0 0\n5 0 0 1\n6 0 0 1\n"
    assert len(fake_segment) == 3
    code, _, err = run(capsys, "segment", *inputs, "-o", tmp_path / "new.ply", "-q")
    assert code == 2 and "names a point file, but several inputs need a folder" in one_error_line(err)
    assert not (tmp_path / "new.ply").exists()


def test_single_input_output_file_in_another_format(tmp_path: Path, capsys, fake_segment: list[dict]) -> None:
    src = make_ply(tmp_path / "scan.ply")
    code, _, _ = run(capsys, "segment", src, "-o", tmp_path / "scan.npz", "-q")
    with np.load(tmp_path / "scan.npz") as npz:
        assert code == 0 and npz["instance"].shape == (500,) and npz["xyz"].dtype == np.float64
    code, _, _ = run(capsys, "segment", src, "-o", f"{tmp_path / 'new'}/", "-q")  # a new folder
    assert code == 0 and (tmp_path / "new" / "scan.ply").is_file()


def test_refusals_leave_everything_untouched(tmp_path: Path, capsys, fake_segment: list[dict]) -> None:
    src = make_ply(tmp_path / "scan.ply")
    before = sha256(src)
    existing = tmp_path / "scan.lrgseg.ply"
    existing.write_bytes(b"old result")
    code, _, err = run(capsys, "segment", src)
    assert code == 2 and "scan.lrgseg.ply: already exists (use --force" in one_error_line(err)
    assert existing.read_bytes() == b"old result" and fake_segment == []
    code, _, err = run(capsys, "segment", src, "-o", src, "--force")
    assert code == 2 and "never overwrites its input" in one_error_line(err)
    code, _, err = run(capsys, "segment", src, "-o", tmp_path, "--force")  # a folder holding the input
    assert code == 2 and "never overwrites its input" in one_error_line(err)
    code, _, _ = run(capsys, "segment", src, "--force", "-q")
    assert code == 0 and existing.read_bytes() != b"old result"
    labelled = existing
    calls = len(fake_segment)
    code, _, err = run(capsys, "segment", labelled, "-o", tmp_path / "again.ply", "-q")
    assert code == 2 and "already has a field 'instance'" in one_error_line(err)
    assert not (tmp_path / "again.ply").exists() and len(fake_segment) == calls  # refused before segmenting
    code, _, _ = run(capsys, "segment", labelled, "-o", tmp_path / "again.ply", "--force", "-q")
    assert code == 0 and (tmp_path / "again.ply").is_file()
    code, _, err = run(capsys, "segment", src, src, "-o", tmp_path / "twice")
    assert code == 2 and "would both be written" in one_error_line(err)
    assert sha256(src) == before


@pytest.mark.parametrize(
    ("option", "message"),
    [
        (["--search", "sideways"], "--search 'sideways': unknown; choose from greedy"),
        (["--device", "tpu"], "--device 'tpu': unknown"),
        (["--voxel-size", "0"], "--voxel-size 0: must be a positive"),
        (["--voxel-size", "nan"], "must be a positive"),
        (["--seed", "-3"], "--seed -3: must be a whole number, 0 or more"),
        (["--field", "my field"], "--field 'my field'"),
        (["--columns", "xyzq"], "unknown letter 'q'"),
        (["--model", "missing.pt"], "--model 'missing.pt': no such file"),
        (["--model", "Default"], "--model 'Default': no such file (bundled: default, rgbd, rooms)"),
        (["--method", "magic"], "--method 'magic': unknown"),
        (["--min-points", "-1"], "--min-points -1: must be a whole number, 0 or more"),
    ],
)
def test_options_are_checked_before_reading(
    tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch, fake_segment: list[dict], option: list[str], message: str
) -> None:
    src = make_ply(tmp_path / "scan.ply")

    def no_read(*args, **kwargs):
        raise AssertionError("a file was read before the options were checked")

    monkeypatch.setattr("lrgseg.io.read", no_read)
    code, _, err = run(capsys, "segment", src, *option)
    assert code == 2 and message in one_error_line(err)
    assert not (tmp_path / "scan.lrgseg.ply").exists()


def test_cuda_request_without_cuda(tmp_path: Path, capsys, fake_segment: list[dict]) -> None:
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    code, _, err = run(capsys, "segment", make_ply(tmp_path / "scan.ply"), "--device", "cuda")
    assert code == 2 and "no CUDA device" in one_error_line(err)


def test_bad_input_in_a_batch(tmp_path: Path, capsys, fake_segment: list[dict]) -> None:
    good = make_ply(tmp_path / "good.ply")
    bad = tmp_path / "bad.las"
    bad.write_bytes(b"LASF" + bytes(50))
    nan = tmp_path / "nan.txt"
    nan.write_text("0 0 0\nnan 1 1\n3 3 3\n")
    code, _, err = run(capsys, "segment", bad, good, nan, "-o", tmp_path / "out", "-q", "--workers", "1")
    lines = err.splitlines()
    assert code == 2
    assert [line.split(":")[1].strip() for line in lines] == ["error", "warning"]
    assert "bad.las: cannot read as LAS" in lines[0] and "nan.txt: non-finite points" in lines[1]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["good.ply", "nan.txt", "nan.txt.json"]
    assert (tmp_path / "out" / "nan.txt").read_text().splitlines()[2] == "nan 1 1 -1"


def test_a_batch_side_by_side_gives_each_file_its_own_labels(tmp_path: Path, capsys) -> None:
    """Small files run in this process and a helper at once: the same bytes as one after another,
    each file's lines, warnings and errors told, the bad file failing alone (exit 2)."""
    inputs = [make_ply(tmp_path / f"scan{i}.ply", n=400 + 100 * i) for i in range(4)]
    nan = tmp_path / "nan.txt"
    nan.write_text("".join(f"{i % 7} {i // 7} 0\n" for i in range(60)) + "nan 1 1\n")
    bad = tmp_path / "bad.las"
    bad.write_bytes(b"LASF" + bytes(50))
    batch = [*inputs, nan, bad]
    flags = ["--method", "smoothness", "--voxel-size", "0.05"]
    code, _, err = run(capsys, "segment", *batch, "-o", tmp_path / "one", *flags, "--workers", "1")
    assert code == 2 and "bad.las: cannot read as LAS" in err
    code, _, err = run(capsys, "segment", *batch, "-o", tmp_path / "two", *flags, "--workers", "2")
    lines = err.splitlines()
    assert code == 2 and sum("lrgseg: error: " in line and "bad.las: cannot read as LAS" in line for line in lines) == 1
    assert (
        sum(line.startswith("lrgseg: warning: ") and "nan.txt: 1 point(s) with NaN/Inf" in line for line in lines) == 1
    )
    assert {line.split("]")[0] for line in lines if "unlabelled" in line} == {f"lrgseg: [{k}/6" for k in range(1, 6)}
    written = sorted(p.name for p in (tmp_path / "one").iterdir())
    assert written == sorted(p.name for p in (tmp_path / "two").iterdir()) and len(written) == 6  # + nan's sidecar
    for name in written:
        assert sha256(tmp_path / "one" / name) == sha256(tmp_path / "two" / name), name
    code, _, err = run(capsys, "segment", *inputs, "-o", tmp_path / "two", *flags)  # every existing one named
    assert code == 2 and "scan0.ply: already exists, and 3 more: " in one_error_line(err) and "scan3.ply" in err


def test_missing_input_stops_before_any_work(tmp_path: Path, capsys, fake_segment: list[dict]) -> None:
    good = make_ply(tmp_path / "good.ply")
    code, _, err = run(capsys, "segment", good, tmp_path / "gone.las", "-o", tmp_path / "out")
    assert code == 2 and "gone.las: no such file" in one_error_line(err)
    assert fake_segment == [] and not (tmp_path / "out").exists()


def test_real_segment_run(tmp_path: Path, capsys) -> None:
    """End to end through the real ``Segmenter.segment``: the bundled network if present, else a baseline."""
    baselines = pytest.importorskip("lrgseg.baselines")
    method = "lrgnet" if bundled_model_path("default").is_file() else next(iter(baselines.METHODS))
    src = make_ply(tmp_path / "boxes.ply", n=1500, double=False, faces=False)
    code, _, err = run(capsys, "segment", src, "--device", "cpu", "--method", method, "-q")
    assert code == 0, err
    labels = plyfile.PlyData.read(str(tmp_path / "boxes.lrgseg.ply"))["vertex"]["instance"]
    assert labels.dtype == np.int32 and labels.shape == (1500,) and labels.max() >= 1
    code, _, _ = run(capsys, "segment", src, "--device", "cpu", "--method", method, "-q", "-o", tmp_path / "again.ply")
    again = plyfile.PlyData.read(str(tmp_path / "again.ply"))["vertex"]["instance"]
    assert code == 0 and np.array_equal(again, labels)  # same input, seed and device: same labels


def test_a_bad_checkpoint_is_refused_before_any_input_is_read_and_a_run_folder_names_its_model(
    tmp_path: Path, capsys
) -> None:
    inputs = [make_ply(tmp_path / "a.ply"), make_ply(tmp_path / "b.ply")]
    bad = tmp_path / "bad.pt"
    bad.write_bytes(bundled_model_path("default").read_bytes()[:1000])  # cut short
    code, _, err = run(capsys, "segment", *inputs, "-o", tmp_path / "out", "--model", bad, "-q")
    assert code == 2 and "bad.pt: not an lrgseg model checkpoint" in one_error_line(err)
    assert not (tmp_path / "out").exists()
    run_folder = tmp_path / "run1"  # what lrgseg train writes: the folder stands for its model.pt
    run_folder.mkdir()
    (run_folder / "model.pt").write_bytes(bundled_model_path("default").read_bytes())
    code, _, err = run(capsys, "segment", inputs[0], "-o", tmp_path / "one.ply", "--model", run_folder, "-q")
    assert code == 0, err


def test_a_run_that_writes_nothing_leaves_no_output_folder(tmp_path: Path, capsys) -> None:
    np.save(tmp_path / "nan.npy", np.full((20, 3), np.nan))
    code, _, err = run(capsys, "segment", tmp_path / "nan.npy", "-o", tmp_path / "out/", "--method", "normal", "-q")
    assert code == 2 and not (tmp_path / "out").exists(), err
    good = make_ply(tmp_path / "good.ply")
    code, _, _ = run(capsys, "segment", good, tmp_path / "nan.npy", "-o", tmp_path / "out", "--method", "normal", "-q")
    assert code == 2 and sorted(p.name for p in (tmp_path / "out").iterdir()) == ["good.ply"]  # what was written stays


def test_a_folder_stands_for_its_scans_and_not_for_the_labelled_copies_beside_them(
    tmp_path: Path, capsys, fake_segment: list[dict]
) -> None:
    scans = tmp_path / "scans"
    scans.mkdir()
    for name in ("a.ply", "b.ply"):
        make_ply(scans / name)
    code, _, err = run(capsys, "segment", scans, "-q")
    assert code == 0, err
    assert sorted(p.name for p in scans.iterdir()) == ["a.lrgseg.ply", "a.ply", "b.lrgseg.ply", "b.ply"]
    code, _, err = run(capsys, "segment", scans, "-q")  # the copies are outputs now, never inputs
    assert code == 2 and "a.lrgseg.ply: already exists, and 1 more" in one_error_line(err)
    code, _, err = run(capsys, "segment", scans, "-o", tmp_path / "out", "-q")
    assert code == 0 and sorted(p.name for p in (tmp_path / "out").iterdir()) == ["a.ply", "b.ply"]
    only = tmp_path / "only"
    only.mkdir()
    (scans / "a.lrgseg.ply").rename(only / "a.lrgseg.ply")
    code, _, err = run(capsys, "segment", only, "-q")
    assert code == 2 and "only labelled copies" in one_error_line(err)
