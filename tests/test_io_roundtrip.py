"""Write-with-label round trips: every input field, header and metadata survive; only the label is added."""

from __future__ import annotations

import warnings
from pathlib import Path

import laspy
import numpy as np
import plyfile
import pytest
from conftest import SHARED_DATA, make_las, make_ply, sha256

from lrgseg import io
from lrgseg.errors import OutputError

LAS_FILES = sorted(p.name for p in (SHARED_DATA / "las").glob("*.la[sz]")) if SHARED_DATA.is_dir() else []
PLY_FILES = sorted(p.name for p in (SHARED_DATA / "ply").glob("*.ply")) if SHARED_DATA.is_dir() else []


def _labels(n: int) -> np.ndarray:
    return (np.arange(n) % 11 - 1).astype(np.int32)


def _vlr_key(vlr) -> tuple:
    return vlr.user_id, vlr.record_id, vlr.description, bytes(vlr.record_data_bytes())


def _kept_vlrs(vlrs) -> list[tuple]:
    """VLRs that must survive unchanged (the Extra Bytes VLR gains the label; COPC ones are dropped)."""
    skip = (laspy.vlrs.known.ExtraBytesVlr, laspy.copc.CopcInfoVlr, laspy.copc.CopcHierarchyVlr)
    return [_vlr_key(v) for v in (vlrs or []) if not isinstance(v, skip)]


def assert_las_labelled_copy(src: Path, out: Path, labels: np.ndarray, field: str = "instance") -> None:
    a, b = laspy.read(src), laspy.read(out)
    ha, hb = a.header, b.header
    for name in a.points.array.dtype.names:  # raw records, X/Y/Z integers included
        assert np.array_equal(a.points.array[name], b.points.array[name]), name
    assert np.array_equal(np.asarray(b[field]), labels)
    assert b.points.array.dtype[field] == np.int32
    assert hb.version == ha.version and hb.point_format.id == ha.point_format.id
    assert np.array_equal(hb.scales, ha.scales) and np.array_equal(hb.offsets, ha.offsets)
    assert np.array_equal(hb.mins, ha.mins) and np.array_equal(hb.maxs, ha.maxs)
    for attr in (
        "file_source_id",
        "uuid",
        "system_identifier",
        "generating_software",
        "creation_date",
        "extra_header_bytes",
        "extra_vlr_bytes",
    ):
        assert getattr(hb, attr) == getattr(ha, attr), attr
    assert hb.global_encoding.value == ha.global_encoding.value
    assert np.array_equal(hb.number_of_points_by_return, ha.number_of_points_by_return)
    # the legacy point count and counts by return (bytes 107-131), which laspy zeroes in LAS 1.4 files
    # of point formats 0-5, and LAS 1.0-1.3 readers read
    assert src.read_bytes()[107:131] == out.read_bytes()[107:131]
    assert _kept_vlrs(hb.vlrs) == _kept_vlrs(ha.vlrs)
    assert _kept_vlrs(hb.evlrs) == _kept_vlrs(ha.evlrs)
    assert io.read(out).crs == io.read(src).crs
    struct = next(
        s
        for s in hb.vlrs.get("ExtraBytesVlr")[0].extra_bytes_structs
        if s.name.rstrip(b"\0") == b"instance" or s.name.rstrip(b"\0") == field.encode()
    )
    assert struct.description.rstrip(b"\0").startswith(b"lrgseg instance id")
    assert list(struct.no_data[:1]) == [-1]
    valid = labels[labels >= 0]
    assert (struct.min[0], struct.max[0]) == (valid.min(), valid.max())
    assert hb.are_points_compressed == (out.suffix.lower() == ".laz")


def assert_ply_labelled_copy(src: Path, out: Path, labels: np.ndarray, field: str = "instance") -> None:
    a, b = plyfile.PlyData.read(str(src)), plyfile.PlyData.read(str(out))
    assert (b.text, b.byte_order) == (a.text, a.byte_order)
    assert b.comments == a.comments and b.obj_info == a.obj_info
    assert [e.name for e in b.elements] == [e.name for e in a.elements]
    for ea, eb in zip(a.elements, b.elements):
        assert len(ea.data) == len(eb.data)
        for prop in ea.properties:
            assert eb.ply_property(prop.name).val_dtype == prop.val_dtype, prop.name
            assert np.array_equal(np.asarray(ea.data[prop.name].tolist()), np.asarray(eb.data[prop.name].tolist()))
    vertex = b["vertex"]
    assert vertex.ply_property(field).val_dtype == "i4"
    assert [p.name for p in vertex.properties] == [p.name for p in a["vertex"].properties] + [field]
    assert np.array_equal(vertex.data[field], labels)


def _write_labelled(src: Path, out: Path) -> np.ndarray:
    cloud = io.read(src)
    labels = _labels(len(cloud))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*COPC.*")
        io.write(cloud, out, labels=labels)
    return labels


@pytest.mark.parametrize("name", LAS_FILES)
def test_shared_las_roundtrip(shared_data: Path, tmp_path: Path, name: str) -> None:
    src = shared_data / "las" / name
    before = sha256(src)
    out = tmp_path / f"out{src.suffix}"
    labels = _write_labelled(src, out)
    assert_las_labelled_copy(src, out, labels)
    assert sha256(src) == before


@pytest.mark.parametrize("name", PLY_FILES)
def test_shared_ply_roundtrip(shared_data: Path, tmp_path: Path, name: str) -> None:
    src = shared_data / "ply" / name
    out = tmp_path / "out.ply"
    labels = _write_labelled(src, out)
    assert_ply_labelled_copy(src, out, labels)


@pytest.mark.parametrize("encoding", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_generated_ply_roundtrip(tmp_path: Path, encoding: str) -> None:
    src = make_ply(tmp_path / "in.ply", encoding=encoding)
    labels = _write_labelled(src, tmp_path / "out.ply")
    assert_ply_labelled_copy(src, tmp_path / "out.ply", labels)
    cloud = io.read(tmp_path / "out.ply")
    assert cloud.fields["x"].dtype == np.float64 and cloud.xyz[0, 1] > 4e6


@pytest.mark.parametrize(
    ("point_format", "version", "ext"), [(3, "1.2", ".las"), (6, "1.4", ".las"), (7, "1.4", ".laz"), (8, "1.4", ".las")]
)
def test_generated_las_roundtrip(tmp_path: Path, point_format: int, version: str, ext: str) -> None:
    src = make_las(tmp_path / f"in{ext}", point_format=point_format, version=version)
    for out_ext in (".las", ".laz"):
        out = tmp_path / f"out{out_ext}"
        labels = _write_labelled(src, out)
        assert_las_labelled_copy(src, out, labels)
    cloud = io.read(src)
    assert cloud.crs == "EPSG:32632 WGS 84 / UTM zone 32N"
    assert cloud.xyz[:, 1].min() > 5e6 - 1


def test_las_label_field_name_and_replace(tmp_path: Path) -> None:
    src = make_las(tmp_path / "in.las", point_format=6)
    out = tmp_path / "out.las"
    labels = _labels(600)
    io.write(io.read(src), out, labels=labels, field="ClusterID")
    assert_las_labelled_copy(src, out, labels, field="ClusterID")
    labelled = io.read(out)
    with pytest.raises(OutputError, match="already has a field 'ClusterID'"):
        io.write(labelled, tmp_path / "again.las", labels=labels, field="ClusterID")
    assert not (tmp_path / "again.las").exists()
    io.write(labelled, tmp_path / "again.las", labels=labels[::-1].copy(), field="ClusterID", replace_field=True)
    again = laspy.read(tmp_path / "again.las")
    assert list(again.point_format.extra_dimension_names) == ["ClusterID"]
    assert np.array_equal(np.asarray(again["ClusterID"]), labels[::-1])
    # laspy's, lidR's and PDAL's spellings alike
    for name in ("classification", "Classification", "USER_DATA", "ReturnNumber", "gpstime", "GpsTime"):
        with pytest.raises(OutputError, match="standard LAS dimension"):
            io.write(labelled, tmp_path / "c.las", labels=labels, field=name, replace_field=True)


def test_npy_npz_txt_roundtrip(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    table = np.hstack([rng.random((50, 3)) * 10 + [7e5, 5e6, 0], rng.integers(0, 256, (50, 3))])
    labels = _labels(50)
    np.save(tmp_path / "t.npy", table)
    io.write(io.read(tmp_path / "t.npy"), tmp_path / "o.npy", labels=labels)
    out = np.load(tmp_path / "o.npy")
    assert list(out.dtype.names) == ["x", "y", "z", "red", "green", "blue", "instance"]
    assert np.array_equal(np.stack([out[k] for k in out.dtype.names[:6]], axis=1), table)
    assert np.array_equal(out["instance"], labels)

    np.savez(
        tmp_path / "a.npz",
        xyz=table[:, :3],
        rgb=table[:, 3:].astype(np.uint8),
        normals=rng.random((50, 3)),
        meta=np.arange(4),
    )
    io.write(io.read(tmp_path / "a.npz"), tmp_path / "o.npz", labels=labels)
    with np.load(tmp_path / "o.npz") as npz, np.load(tmp_path / "a.npz") as orig:
        assert set(npz.files) == set(orig.files) | {"instance"}
        for key in orig.files:
            assert np.array_equal(npz[key], orig[key]) and npz[key].dtype == orig[key].dtype
        assert np.array_equal(npz["instance"], labels)

    rows = [" ".join(repr(float(v)) for v in row[:3]) + " " + " ".join(str(int(v)) for v in row[3:]) for row in table]
    (tmp_path / "t.txt").write_text("# scan\n" + "\n".join(rows) + "\n")
    io.write(io.read(tmp_path / "t.txt"), tmp_path / "o.txt", labels=labels)
    lines = (tmp_path / "o.txt").read_text().splitlines()
    assert lines[:2] == ["# scan", "# x y z red green blue instance"]
    assert lines[2:] == [f"{row} {lab}" for row, lab in zip(rows, labels)]
    back = io.read(tmp_path / "o.txt")
    assert np.array_equal(back.xyz, table[:, :3]) and np.array_equal(back.fields["instance"], labels)


@pytest.mark.parametrize("name", [f"las/{n}" for n in LAS_FILES] + [f"ply/{n}" for n in PLY_FILES])
def test_shared_convert_to_npz_keeps_every_field(shared_data: Path, tmp_path: Path, name: str) -> None:
    src = io.read(shared_data / name)
    io.write(src, tmp_path / "out.npz")
    back = io.read(tmp_path / "out.npz")
    assert np.array_equal(back.xyz, src.xyz)
    for field, values in src.fields.items():
        assert back.fields[field].dtype == values.dtype and np.array_equal(back.fields[field], values), field


@pytest.mark.parametrize("via", [".ply", ".npz"])
def test_las_through_another_format_and_back_keeps_header_colour_and_crs(tmp_path: Path, via: str) -> None:
    """LAS -> PLY/NPZ -> LAS used to give LAS 1.4 format 7, colour x 257 (68 -> 17476) and no CRS (issue 21)."""
    src = make_las(tmp_path / "a.las", point_format=3, version="1.2", color_bits=8)
    with pytest.warns(UserWarning, match=f"{via[1:].upper()} cannot keep .*1 VLR"):
        io.write(io.read(src), tmp_path / f"b{via}")
    assert io.read(tmp_path / f"b{via}").crs == io.read(src).crs
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing is quantised, rescaled or dropped on the way back
        io.write(io.read(tmp_path / f"b{via}"), tmp_path / "c.laz")
    a, c = laspy.read(src), laspy.read(tmp_path / "c.laz")
    assert (str(c.header.version), c.header.point_format.id) == ("1.2", 3)
    assert np.array_equal(c.header.scales, a.header.scales) and np.array_equal(c.header.offsets, a.header.offsets)
    for name in a.point_format.dimension_names:
        assert np.array_equal(c[name], a[name]), name
    assert io.read(tmp_path / "c.laz").crs == io.read(src).crs


def test_integer_coordinates_come_back_in_their_own_type(tmp_path: Path) -> None:
    """An int32 table stays int32, and an int64 beyond 2**53 keeps its last digit (float64 would not)."""
    base = (np.random.default_rng(0).random((40, 3)) * 1000).astype(np.int64)
    for dtype, offset in ((np.int32, 0), (np.int64, 1 << 60)):
        table = (base + offset).astype(dtype)
        np.save(tmp_path / "t.npy", table)
        io.write(io.read(tmp_path / "t.npy"), tmp_path / "o.npy", labels=np.zeros(40, np.int32))
        out = np.load(tmp_path / "o.npy")
        for k, name in enumerate("xyz"):
            assert out[name].dtype == dtype and np.array_equal(out[name], table[:, k])
