"""``lrgseg info`` and ``lrgseg convert``, usage errors, and the exit-status contract."""

from __future__ import annotations

import json
from pathlib import Path

import laspy
import numpy as np
import pytest
from conftest import make_las, make_ply, one_error_line, run, sha256

from lrgseg import cli, io


def test_info_human_and_json(tmp_path: Path, capsys) -> None:
    las = make_las(tmp_path / "tile.laz", point_format=7)
    ply = make_ply(tmp_path / "a.ply")
    code, out, err = run(capsys, "info", las, ply)
    assert code == 0 and err == ""
    assert "tile.laz: LAS, 600 points, LAS 1.4 point format 7 (compressed)" in out
    assert "crs        EPSG:32632 WGS 84 / UTM zone 32N" in out
    assert "a.ply: PLY, 500 points, binary_little_endian" in out and "x float64" in out
    code, out, _ = run(capsys, "info", "--json", "--full", las, ply)
    info = json.loads(out)
    assert code == 0 and [i["points"] for i in info] == [600, 500]
    assert info[0]["color"] and info[0]["intensity"] and info[0]["las"]["scales"] == [0.001, 0.001, 0.001]
    assert info[0]["bounds"]["min"][1] > 4_999_999


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_info_reads_only_the_header_unless_full(tmp_path: Path, capsys, suffix: str) -> None:
    """The default describes a LAS/LAZ file from its header: the same count, fields, bounds and CRS as
    --full, while its point records (here cut short) are never read; --full reads them and refuses."""
    las = make_las(tmp_path / f"tile{suffix}", point_format=7, evlr=False)  # the cut below hits points only
    code, out, _ = run(capsys, "info", "--json", "--full", las)
    full = json.loads(out)[0]
    code_header, out, _ = run(capsys, "info", "--json", las)
    header = json.loads(out)[0]
    assert code == code_header == 0 and header["color"] is None and full["color"]
    for key in ("points", "fields", "bounds", "crs", "las"):
        assert header[key] == full[key], key
    data = las.read_bytes()
    offset = laspy.open(las).header.offset_to_point_data
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(data[: offset + (len(data) - offset) // 2])
    code, out, _ = run(capsys, "info", cut)
    if suffix == ".laz":  # points unread: described from the header
        assert code == 0 and "600 points" in out and "not scanned" in out
    else:  # an uncompressed file's size shows the cut without reading it
        assert code == 2
    code, _, err = run(capsys, "info", "--full", cut)
    assert code == 2 and "truncated" in one_error_line(err)


def test_info_bad_file_among_good(tmp_path: Path, capsys) -> None:
    ply = make_ply(tmp_path / "a.ply")
    (tmp_path / "scan.pcd").write_text("VERSION .7\n")
    code, out, err = run(capsys, "info", tmp_path / "scan.pcd", ply)
    assert code == 2 and "a.ply: PLY" in out
    assert "scan.pcd: PCD is not supported" in one_error_line(err)


def test_convert_cross_format_keeps_fields(tmp_path: Path, capsys) -> None:
    src = make_las(tmp_path / "in.las", point_format=8)
    before = sha256(src)
    code, _, err = run(capsys, "convert", src, tmp_path / "out.ply", "--quiet")
    assert code == 0
    assert err.startswith("lrgseg: warning: ") and "16-bit colour written as 8-bit PLY" in err
    a, b = io.read(src), io.read(tmp_path / "out.ply")
    for name in ("x", "y", "z", "intensity", "classification", "gps_time", "nir", "point_source_id"):
        assert np.array_equal(a.fields[name], b.fields[name]), name
    assert sha256(src) == before


def test_convert_same_format_is_exact(tmp_path: Path, capsys) -> None:
    src = make_las(tmp_path / "in.las", point_format=6)
    code, _, err = run(capsys, "convert", src, tmp_path / "out.laz")
    assert code == 0 and "out.laz: 600 points" in err
    a, b = laspy.read(src), laspy.read(tmp_path / "out.laz")
    assert a.points.array.tobytes() == b.points.array.tobytes()
    assert b.header.are_points_compressed


def test_convert_refusals(tmp_path: Path, capsys) -> None:
    src = make_ply(tmp_path / "in.ply")
    before = sha256(src)
    out = tmp_path / "out.las"
    out.write_bytes(b"keep me")
    code, _, err = run(capsys, "convert", src, out)
    assert code == 2 and "out.las: already exists (use --force" in one_error_line(err)
    assert out.read_bytes() == b"keep me"
    code, _, err = run(capsys, "convert", src, src, "--force")
    assert code == 2 and "never overwrites its input" in one_error_line(err)
    code, _, err = run(capsys, "convert", src, tmp_path / "out.pcd")
    assert code == 2 and "PCD is not supported" in one_error_line(err)
    code, _, err = run(capsys, "convert", src, tmp_path / "missing" / "o.ply")
    assert code == 2 and "does not exist" in one_error_line(err)
    code, _, err = run(capsys, "convert", tmp_path / "nope.ply", tmp_path / "o.ply")
    assert code == 2 and "nope.ply: no such file" in one_error_line(err)
    code, _, _ = run(capsys, "convert", src, out, "--force", "-q")
    assert code == 0 and laspy.read(out).header.point_count == 500
    assert sha256(src) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.ply", "out.las"]


def test_convert_columns(tmp_path: Path, capsys) -> None:
    np.save(tmp_path / "t.npy", np.random.default_rng(0).random((10, 5)))
    code, _, err = run(capsys, "convert", tmp_path / "t.npy", tmp_path / "o.ply")
    assert code == 2 and "--columns" in one_error_line(err)
    code, _, _ = run(capsys, "convert", tmp_path / "t.npy", tmp_path / "o.ply", "--columns", "xyzi_", "-q")
    assert code == 0 and "col4" in io.read(tmp_path / "o.ply").fields
    code, _, err = run(capsys, "convert", tmp_path / "t.npy", tmp_path / "p.ply", "--columns", "xyzw_")
    assert code == 2 and "unknown letter 'w'" in one_error_line(err)


def test_usage_errors_are_one_line_exit_2(capsys) -> None:
    code, _, err = run(capsys, "bogus")
    assert code == 2 and "No such command 'bogus'" in one_error_line(err)
    code, _, err = run(capsys, "info")
    assert code == 2 and "Missing argument" in one_error_line(err)
    code, out, _ = run(capsys, "--version")
    assert code == 0 and out.startswith("lrgseg ")
    code, out, _ = run(capsys, "--help")
    assert code == 0 and "segment" in out and "convert" in out


def test_unexpected_error_exit_1_and_debug(tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch) -> None:
    src = make_ply(tmp_path / "in.ply")

    def boom(*args, **kwargs):
        raise ZeroDivisionError("oops")

    monkeypatch.setattr("lrgseg.io.read", boom)
    code, _, err = run(capsys, "info", src)
    line = one_error_line(err)
    assert code == 1 and "unexpected ZeroDivisionError: oops" in line and "LRGSEG_DEBUG=1" in line
    monkeypatch.setenv("LRGSEG_DEBUG", "1")
    with pytest.raises(ZeroDivisionError):
        cli.main(["info", str(src)])


def _bad_inputs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """name -> (bad file, words its error line must contain)."""
    las = make_las(tmp_path / "good.las")
    (tmp_path / "cut.las").write_bytes(las.read_bytes()[:-700])
    (tmp_path / "empty.ply").write_bytes(b"")
    (tmp_path / "none.txt").write_text("# header only\n")
    (tmp_path / "scan.pcd").write_text("VERSION .7\n")
    (tmp_path / "scan.e57").write_bytes(b"ASTM-E57")
    return {
        "missing": (tmp_path / "missing.laz", "missing.laz: no such file"),
        "truncated": (tmp_path / "cut.las", "cut.las: LAS file is truncated: its header says 600 points, it holds"),
        "empty": (tmp_path / "empty.ply", "empty.ply: file is empty (0 bytes)"),
        "no points": (tmp_path / "none.txt", "none.txt: text file has 0 points"),
        "pcd": (tmp_path / "scan.pcd", "scan.pcd: PCD is not supported"),
        "e57": (tmp_path / "scan.e57", "scan.e57: E57 is not supported"),
    }


@pytest.mark.parametrize("case", ["missing", "truncated", "empty", "no points", "pcd", "e57"])
@pytest.mark.parametrize("command", ["convert", "segment", "info"])
def test_bad_input_one_line_exit_2_nothing_written(
    tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch, case: str, command: str
) -> None:
    from lrgseg.pipeline import Segmenter

    monkeypatch.setattr(Segmenter, "segment", lambda self, cloud, *a, **kw: np.zeros(len(cloud), np.int32))
    bad, words = _bad_inputs(tmp_path)[case]
    before = sha256(bad) if bad.exists() else None
    listing = sorted(p.name for p in tmp_path.iterdir())
    args = {
        "convert": ["convert", bad, tmp_path / "out.ply"],
        "segment": ["segment", bad, "-o", tmp_path / "out.ply"],
        "info": ["info", bad],
    }[command]
    code, _, err = run(capsys, *args)
    assert code == 2 and words in one_error_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == listing  # nothing written, not even a temporary file
    assert (sha256(bad) if bad.exists() else None) == before


def test_convert_carries_an_outputs_record_to_the_new_formats_place(tmp_path, capsys):
    """A labelled file stays traceable through conversions: LAS VLR -> PLY comment -> NPY sidecar -> LAS."""
    src = make_ply(tmp_path / "scan.ply")
    code, _, err = run(capsys, "segment", src, "-o", tmp_path / "a.las", "--method", "normal", "--seed", "5", "-q")
    assert code == 0, err
    for a, b in (("a.las", "b.ply"), ("b.ply", "c.npy"), ("c.npy", "d.las")):
        code, _, err = run(capsys, "convert", tmp_path / a, tmp_path / b, "-q")
        assert code == 0 and "lrgseg/1" not in err, err
        assert io.provenance_of(io.read(tmp_path / b))["seed"] == 5, b
    assert (tmp_path / "c.npy.json").is_file()
    (tmp_path / "c.npy").unlink()
    code, _, err = run(capsys, "convert", tmp_path / "b.ply", tmp_path / "c.npy", "-q")  # its sidecar is in the way
    assert code == 2 and "c.npy.json: already exists" in one_error_line(err) and not (tmp_path / "c.npy").exists()
