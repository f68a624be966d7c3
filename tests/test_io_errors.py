"""Bad input and output: one clear error naming the file, nothing half-written, input untouched."""

from __future__ import annotations

import os
from pathlib import Path

import laspy
import numpy as np
import plyfile
import pytest
from conftest import make_las, make_ply, sha256

from lrgseg import io
from lrgseg.errors import InputError, OutputError
from lrgseg.io import atomic

EXTENSIONS = [".ply", ".las", ".laz", ".npy", ".npz", ".txt", ".xyz", ".pts"]


def test_missing_and_empty_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="nope.las: no such file"):
        io.read(tmp_path / "nope.las")
    for ext in EXTENSIONS:
        (tmp_path / f"e{ext}").write_bytes(b"")
        with pytest.raises(InputError, match=r"empty \(0 bytes\)"):
            io.read(tmp_path / f"e{ext}")
    (tmp_path / "dir.ply").mkdir()
    with pytest.raises(InputError, match="is a folder"):
        io.read(tmp_path / "dir.ply")


def test_unsupported_extensions(tmp_path: Path) -> None:
    (tmp_path / "a.pcd").write_text("VERSION .7\n")
    with pytest.raises(InputError, match=r"PCD is not supported.*supported: \.ply, \.las"):
        io.read(tmp_path / "a.pcd")
    with pytest.raises(InputError, match=r"unknown extension '\.foo'.*\.npz"):
        io.read(tmp_path / "a.foo")
    with pytest.raises(InputError, match="unknown extension"):
        io.write(io.read(make_ply(tmp_path / "a.ply")), tmp_path / "out.obj")


def test_zero_points(tmp_path: Path) -> None:
    empty = np.zeros(0, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    plyfile.PlyData([plyfile.PlyElement.describe(empty, "vertex")]).write(str(tmp_path / "a.ply"))
    laspy.LasData(laspy.LasHeader(point_format=6, version="1.4")).write(str(tmp_path / "a.las"))
    (tmp_path / "a.txt").write_text("# nothing here\n\n")
    np.save(tmp_path / "a.npy", np.zeros((0, 3)))
    np.savez(tmp_path / "a.npz", xyz=np.zeros((0, 3)))
    for name in ("a.ply", "a.las", "a.txt", "a.npy", "a.npz"):
        with pytest.raises(InputError, match=f"{name}: .*0 points"):
            io.read(tmp_path / name)


def test_truncated_and_corrupt(tmp_path: Path) -> None:
    sources = [
        make_las(tmp_path / "t.las"),
        make_las(tmp_path / "t.laz"),
        make_ply(tmp_path / "t.ply"),
        make_ply(tmp_path / "a.ply", encoding="ascii"),
    ]
    np.save(tmp_path / "t.npy", np.zeros((100, 3)))
    np.savez(tmp_path / "t.npz", xyz=np.zeros((100, 3)))
    sources += [tmp_path / "t.npy", tmp_path / "t.npz"]
    for src in sources:
        data = src.read_bytes()
        cut = tmp_path / f"cut_{src.name}"
        cut.write_bytes(data[: len(data) * 2 // 3])
        said = r"(cannot read as \w+ \(corrupt or truncated|LAS file is truncated: its|its header claims)"
        with pytest.raises(InputError, match=rf"cut_{src.name}: {said}"):
            io.read(cut)
    data = bytearray(sources[0].read_bytes())  # a LAS 1.4 point count 2**32 too large: refused, not allocated
    data[251] += 1
    (tmp_path / "huge.las").write_bytes(bytes(data))
    with pytest.raises(InputError, match="huge.las: LAS file is truncated: its header says 4,294,967,"):
        io.read(tmp_path / "huge.las")
    laz = bytearray(sources[1].read_bytes())
    laz[251] += 1
    (tmp_path / "huge.laz").write_bytes(bytes(laz))
    with pytest.raises(InputError, match="huge.laz: its header says 4,294,967,.* far more than a LAZ file"):
        io.read(tmp_path / "huge.laz")
    np.save(tmp_path / "h.npy", np.zeros((60, 3)))  # an NPY header claiming more than the file: refused
    (tmp_path / "huge.npy").write_bytes((tmp_path / "h.npy").read_bytes().replace(b"(60, 3)", b"(6000000000, 3)"))
    with pytest.raises(InputError, match=r"huge.npy: its header claims 144,000,000,000 bytes of \(6000000000, 3\)"):
        io.read(tmp_path / "huge.npy")
    (tmp_path / "junk.las").write_bytes(b"not a las file at all" * 10)
    with pytest.raises(InputError, match="junk.las: cannot read as LAS"):
        io.read(tmp_path / "junk.las")
    (tmp_path / "ragged.txt").write_text("1 2 3\n4 5\n")
    with pytest.raises(InputError, match="ragged.txt: unreadable numbers or ragged rows"):
        io.read(tmp_path / "ragged.txt")
    (tmp_path / "bin.txt").write_bytes(b"\xff\xfe\x00\x01" * 20)
    with pytest.raises(InputError, match="bin.txt: not a text point file"):
        io.read(tmp_path / "bin.txt")


@pytest.mark.parametrize("ext", [".ply", ".las", ".npy", ".npz", ".txt"])
def test_single_point_and_identical_points(tmp_path: Path, ext: str) -> None:
    for n in (1, 50):
        xyz = np.tile([[500000.25, 5000000.5, 12.0]], (n, 1))
        cloud = io.read(_write_via_npz(tmp_path, xyz, ext))
        assert len(cloud) == n and np.array_equal(cloud.xyz, xyz)
        out = tmp_path / f"o{n}{ext}"
        io.write(cloud, out, labels=np.zeros(n, np.int32))
        assert np.array_equal(io.read(out).fields["instance"], np.zeros(n))


def _write_via_npz(tmp_path: Path, xyz: np.ndarray, ext: str) -> Path:
    """Make an input of format ``ext`` from an xyz array by converting an npz."""
    np.savez(tmp_path / "src.npz", xyz=xyz)
    dst = tmp_path / f"in{len(xyz)}{ext}"
    io.write(io.read(tmp_path / "src.npz"), dst)
    if ext == ".npy":  # a plain 2-D table, the usual .npy layout
        np.save(dst, xyz)
    return dst


def test_nan_and_inf_coordinates_are_kept(tmp_path: Path) -> None:
    (tmp_path / "a.txt").write_text("0 0 0\nnan 1 1\n2 inf 2\n3 3 3\n")
    cloud = io.read(tmp_path / "a.txt")
    assert cloud.finite_mask().tolist() == [True, False, False, True]
    labels = np.array([0, -1, -1, 0], np.int32)
    io.write(cloud, tmp_path / "a.ply", labels=labels)
    back = io.read(tmp_path / "a.ply")
    assert np.isnan(back.xyz[1, 0]) and np.isinf(back.xyz[2, 1])
    assert io.describe(back)["non_finite_points"] == 2
    with pytest.raises(OutputError, match="2 points have NaN/Inf coordinates"):
        io.write(cloud, tmp_path / "a.las", labels=labels)
    assert not (tmp_path / "a.las").exists()


def test_field_already_present(tmp_path: Path) -> None:
    src = make_ply(tmp_path / "in.ply")
    labelled = tmp_path / "l.ply"
    io.write(io.read(src), labelled, labels=np.zeros(500, np.int32))
    cloud = io.read(labelled)
    with pytest.raises(OutputError, match="l.ply: already has a field 'instance'.*--force"):
        io.write(cloud, tmp_path / "again.ply", labels=np.ones(500, np.int32))
    io.write(cloud, tmp_path / "again.ply", labels=np.ones(500, np.int32), replace_field=True)
    again = plyfile.PlyData.read(str(tmp_path / "again.ply"))["vertex"]
    assert [p.name for p in again.properties].count("instance") == 1
    assert np.all(again["instance"] == 1)
    with pytest.raises(OutputError, match="--field"):
        io.write(cloud, tmp_path / "b.ply", labels=np.ones(500, np.int32), field="bad name")


def test_unwritable_output(tmp_path: Path) -> None:
    cloud = io.read(make_ply(tmp_path / "in.ply"))
    with pytest.raises(OutputError, match="does not exist"):
        io.write(cloud, tmp_path / "no" / "such" / "o.ply")
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(OutputError, match="cannot write"):
            io.write(cloud, locked / "o.ply")


def test_atomic_write_leaves_nothing_on_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = make_ply(tmp_path / "in.ply")
    before = sha256(src)
    cloud = io.read(src)
    target = tmp_path / "out.ply"
    target.write_bytes(b"previous result")

    def broken_write(self, stream):
        stream.write(b"ply\nformat binary_little_endian 1.0\n")
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(plyfile.PlyData, "write", broken_write)
    with pytest.raises(RuntimeError, match="disk on fire"):
        io.write(cloud, target, labels=np.zeros(500, np.int32))
    assert target.read_bytes() == b"previous result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.ply", "out.ply"]
    assert sha256(src) == before


def test_atomic_output_permissions(tmp_path: Path) -> None:
    with atomic.atomic_output(tmp_path / "f.bin") as stream:
        stream.write(b"data")
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "f.bin").stat().st_mode & 0o777 == 0o666 & ~umask
