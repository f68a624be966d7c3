"""What each reader makes of its format (columns, colour and intensity scaling) and cross-format writes."""

from __future__ import annotations

import warnings
from pathlib import Path

import laspy
import numpy as np
import plyfile
import pytest
from conftest import make_las, make_ply, two_boxes

from lrgseg import io
from lrgseg.errors import InputError


def test_las_16bit_and_8bit_colour_and_intensity(tmp_path: Path) -> None:
    c16 = io.read(make_las(tmp_path / "c16.las", point_format=3, version="1.2", evlr=False, color_bits=16))
    raw = laspy.read(tmp_path / "c16.las")
    assert np.allclose(c16.colors[:, 0], raw.red / 65535.0)
    assert np.allclose(c16.intensity, raw.intensity / 65535.0)
    c8 = io.read(make_las(tmp_path / "c8.las", point_format=3, version="1.2", evlr=False, color_bits=8))
    _, colors = two_boxes(600)
    assert np.allclose(c8.colors, colors / 255.0)
    assert c8.fields["red"].dtype == np.uint16  # the file's values, untouched
    nocolor = io.read(make_las(tmp_path / "fmt6.las", point_format=6))
    assert nocolor.colors is None and nocolor.intensity is not None


def test_ply_colour_types(tmp_path: Path) -> None:
    cloud = io.read(make_ply(tmp_path / "a.ply"))
    _, colors = two_boxes(500)
    assert np.allclose(cloud.colors, colors / 255.0) and cloud.colors.dtype == np.float32
    vertex = np.zeros(
        4,
        dtype=[
            ("x", "f4"),
            ("y", "f4"),
            ("z", "f4"),
            ("diffuse_red", "f4"),
            ("diffuse_green", "f4"),
            ("diffuse_blue", "f4"),
            ("intensity", "u2"),
        ],
    )
    vertex["diffuse_red"] = [0.0, 0.25, 0.5, 1.0]
    vertex["intensity"] = [0, 10, 200, 255]
    plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex")]).write(str(tmp_path / "f.ply"))
    cloud = io.read(tmp_path / "f.ply")
    assert np.allclose(cloud.colors[:, 0], [0.0, 0.25, 0.5, 1.0])
    assert np.allclose(cloud.intensity, np.array([0, 10, 200, 255]) / 255.0)


@pytest.mark.parametrize(
    ("ncols", "names"),
    [
        (3, ["x", "y", "z"]),
        (4, ["x", "y", "z", "intensity"]),
        (6, ["x", "y", "z", "red", "green", "blue"]),
        (7, ["x", "y", "z", "red", "green", "blue", "intensity"]),
    ],
)
def test_npy_default_columns(tmp_path: Path, ncols: int, names: list[str]) -> None:
    table = np.random.default_rng(0).random((20, ncols)) * 255
    np.save(tmp_path / "t.npy", table)
    cloud = io.read(tmp_path / "t.npy")
    assert list(cloud.fields) == names
    assert (cloud.colors is not None) == (ncols >= 6)
    if ncols >= 6:
        assert np.allclose(cloud.colors, table[:, 3:6] / 255.0)


def test_npy_columns_option_and_structured(tmp_path: Path) -> None:
    table = np.random.default_rng(0).random((20, 5))
    np.save(tmp_path / "t.npy", table)
    with pytest.raises(InputError, match="--columns"):
        io.read(tmp_path / "t.npy")
    cloud = io.read(tmp_path / "t.npy", columns="xyz_i")
    assert list(cloud.fields) == ["x", "y", "z", "col3", "intensity"]
    assert io.read(tmp_path / "t.npy", columns="x,y,z,label,i").fields["label"].shape == (20,)
    with pytest.raises(InputError, match="names 3"):
        io.read(tmp_path / "t.npy", columns="xyz")
    with pytest.raises(InputError, match="unknown letter"):
        io.read(tmp_path / "t.npy", columns="xyzq_")

    rec = np.zeros(
        10,
        dtype=[("X", "f8"), ("Y", "f8"), ("Z", "f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("ring", "u2")],
    )
    rec["red"] = 255
    np.save(tmp_path / "s.npy", rec)
    cloud = io.read(tmp_path / "s.npy")
    assert np.allclose(cloud.colors[:, 0], 1.0) and cloud.fields["ring"].dtype == np.uint16
    io.write(cloud, tmp_path / "o.npy", labels=np.arange(10, dtype=np.int32))
    out = np.load(tmp_path / "o.npy")
    assert out.dtype.names == rec.dtype.names + ("instance",) and np.array_equal(out["instance"], np.arange(10))


def test_npy_float32_table_keeps_dtype(tmp_path: Path) -> None:
    table = np.random.default_rng(0).random((30, 3)).astype(np.float32)
    np.save(tmp_path / "t.npy", table)
    io.write(io.read(tmp_path / "t.npy"), tmp_path / "o.npy", labels=np.full(30, 5, np.int32))
    out = np.load(tmp_path / "o.npy")  # named fields, so that the label reads back by name (issue 21)
    assert [out.dtype[c] for c in "xyz"] == [np.float32] * 3 and out.dtype["instance"] == np.int32
    assert np.array_equal(np.stack([out[c] for c in "xyz"], axis=1), table) and np.all(out["instance"] == 5)
    big = np.full(30, 2**25 + 1, np.int32)  # no longer squeezed into the table's float32
    io.write(io.read(tmp_path / "t.npy"), tmp_path / "p.npy", labels=big)
    assert np.array_equal(io.read(tmp_path / "p.npy").fields["instance"], big)


def test_npz_layouts(tmp_path: Path) -> None:
    xyz, colors = two_boxes(40)
    np.savez(tmp_path / "sep.npz", x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2], colors=colors, intensity=np.arange(40.0))
    cloud = io.read(tmp_path / "sep.npz")
    assert np.array_equal(cloud.xyz, xyz) and np.allclose(cloud.colors, colors / 255.0)
    assert np.allclose(cloud.intensity, np.arange(40) / 255.0)
    np.savez(tmp_path / "pts.npz", points=np.hstack([xyz, colors]))
    assert np.allclose(io.read(tmp_path / "pts.npz").colors, colors / 255.0)
    np.savez(tmp_path / "bad.npz", data=xyz)
    with pytest.raises(InputError, match="no 'xyz' or 'points'"):
        io.read(tmp_path / "bad.npz")


def test_text_variants(tmp_path: Path) -> None:
    (tmp_path / "a.pts").write_text("3\n1.5 2.5 3.5 -100 10 20 30\n4 5 6 2047 255 0 0\n7 8 9 -2048 0 0 255\n")
    cloud = io.read(tmp_path / "a.pts")
    assert list(cloud.fields) == ["x", "y", "z", "intensity", "red", "green", "blue"]
    assert np.allclose(cloud.intensity, [1948 / 4095, 1.0, 0.0])
    io.write(cloud, tmp_path / "o.pts", labels=np.array([0, 1, -1], np.int32))
    assert (tmp_path / "o.pts").read_text() == (
        "3\n// x y z intensity red green blue instance\n"
        "1.5 2.5 3.5 -100 10 20 30 0\n4 5 6 2047 255 0 0 1\n7 8 9 -2048 0 0 255 -1\n"
    )
    assert list(io.read(tmp_path / "o.pts").fields)[-1] == "instance"

    (tmp_path / "b.xyz").write_text("//X,Y,Z,R,G,B\r\n0.1,0.2,0.3,0.5,0.5,1.0\r\n1,2,3,0,0,0\r\n")
    cloud = io.read(tmp_path / "b.xyz")
    assert np.allclose(cloud.colors[0], [0.5, 0.5, 1.0])  # float colour already in [0,1]
    io.write(cloud, tmp_path / "o.xyz", labels=np.array([4, 5], np.int32))
    assert (
        tmp_path / "o.xyz"
    ).read_bytes() == b"//X,Y,Z,R,G,B,instance\r\n0.1,0.2,0.3,0.5,0.5,1.0,4\r\n1,2,3,0,0,0,5\r\n"

    (tmp_path / "d.xyz").write_text("0.1,0.2,0.3\n1,2,3\n")  # no header: the one written is comma-separated
    io.write(io.read(tmp_path / "d.xyz"), tmp_path / "od.xyz", labels=np.array([4, 5], np.int32))
    assert (tmp_path / "od.xyz").read_text() == "# x,y,z,instance\n0.1,0.2,0.3,4\n1,2,3,5\n"
    assert list(io.read(tmp_path / "od.xyz").fields) == ["x", "y", "z", "instance"]

    (tmp_path / "c.txt").write_text("x y z\n0 0 0\n1 1 1\n")
    assert list(io.read(tmp_path / "c.txt").fields) == ["x", "y", "z"]


@pytest.mark.parametrize("target", ["ply", "npz", "npy", "txt", "las"])
def test_convert_keeps_fields(tmp_path: Path, target: str) -> None:
    """LAS -> other format -> fields by name, values equal (LAS x/y/z to within the LAS scale)."""
    src = io.read(make_las(tmp_path / "in.laz", point_format=7))
    out = tmp_path / f"out.{target}"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        io.write(src, out)
    back = io.read(out)
    for name, values in src.fields.items():
        assert name in back.fields, name
        if target == "ply" and name in ("red", "green", "blue"):  # PLY colour is 8-bit, what viewers read
            assert np.array_equal(back.fields[name], np.rint(values / 257.0)), name
        elif target == "las" and name in "xyz":
            assert np.allclose(back.fields[name], values, rtol=0, atol=1e-6)
        else:
            assert np.array_equal(back.fields[name], values), name
    assert np.allclose(back.colors, src.colors, atol=0.5 / 255)
    if target == "ply":
        vertex = plyfile.PlyData.read(str(out))["vertex"]
        assert vertex.ply_property("x").val_dtype == "f8" and vertex.ply_property("red").val_dtype == "u1"


@pytest.mark.parametrize("labelled", [True, False])
def test_ply_to_las_and_back(tmp_path: Path, labelled: bool) -> None:
    """The PLY's own fields become named extra dimensions, with or without a label written beside them
    (``lrgseg synth --format las`` writes none)."""
    src = io.read(make_ply(tmp_path / "in.ply", double=False))
    with pytest.warns(UserWarning, match="quantised to LAS scales"):
        io.write(src, tmp_path / "o.las", labels=np.zeros(len(src), np.int32) if labelled else None)
    las = laspy.read(tmp_path / "o.las")
    assert ("instance" in las.point_format.dimension_names) == labelled
    assert (las.return_number == 1).all() and (las.number_of_returns == 1).all()  # LAS has no return 0
    assert las.header.point_format.id == 7 and np.array_equal(las.red, src.fields["red"].astype(np.uint16) * 257)
    assert np.array_equal(np.asarray(las["quality"]), src.fields["quality"])
    assert np.allclose(las.xyz, src.xyz, rtol=0, atol=1e-6)
    back = io.read(tmp_path / "o.las")
    io.write(back, tmp_path / "o.ply")
    again = io.read(tmp_path / "o.ply")
    assert np.array_equal(again.fields["red"], src.fields["red"])
    assert np.array_equal(again.fields["nx"], src.fields["nx"])


@pytest.mark.parametrize("ext", [".ply", ".las", ".laz", ".npy", ".npz", ".txt", ".xyz", ".pts"])
def test_in_memory_cloud_to_every_format(tmp_path: Path, small_cloud, ext: str) -> None:
    """A cloud built in Python (no source file) writes to every format and reads back with its labels."""
    labels = (small_cloud.xyz[:, 0] > 1.5).astype(np.int32)
    out = tmp_path / f"o{ext}"
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*quantised to LAS scales")
        io.write(small_cloud, out, labels=labels)
    columns = {".npy": None, ".pts": "x,y,z,red,green,blue,intensity,instance"}.get(ext)
    back = io.read(out, columns=columns)
    assert np.allclose(back.xyz, small_cloud.xyz, rtol=0, atol=1e-6)
    assert np.allclose(back.colors, small_cloud.colors, atol=0.5 / 255)
    assert np.array_equal(back.fields["instance"], labels)


def test_ascii_ply_with_mixed_polygons(tmp_path: Path) -> None:
    """Faces of 3 and 4 vertices take plyfile's general path; the vertices still round-trip exactly."""
    (tmp_path / "m.ply").write_text(
        "ply\nformat ascii 1.0\ncomment mixed\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\n1 0 0\n1 1 0.1\n0 1 0\n3 0 1 2\n4 0 1 2 3\n"
    )
    cloud = io.read(tmp_path / "m.ply")
    io.write(cloud, tmp_path / "o.ply", labels=np.array([0, 0, 1, 1], np.int32))
    out = plyfile.PlyData.read(str(tmp_path / "o.ply"))
    assert out.text and out.comments == ["mixed"]
    assert np.array_equal(out["vertex"]["z"], np.float32([0, 0, 0.1, 0])) and list(out["vertex"]["instance"]) == [
        0,
        0,
        1,
        1,
    ]
    assert [list(f) for f in out["face"]["vertex_indices"]] == [[0, 1, 2], [0, 1, 2, 3]]


def test_ascii_ply_keeps_the_users_tokens(tmp_path: Path) -> None:
    """Rows come back as the user wrote them, plus the label: 0.649719656 (a float32's 9 digits) is
    not rewritten as the float64 digits 0.6497196555137634 of the same value; a label replacing a
    property in place is formatted."""
    header = (
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    )
    (tmp_path / "t.ply").write_text(header + "0.649719656 1e-3 +2.50\n7 8 9\n3 0 1 1\n")
    io.write(io.read(tmp_path / "t.ply"), tmp_path / "o.ply", labels=np.array([4, -1], np.int32))
    text = (tmp_path / "o.ply").read_text()
    assert text.endswith("end_header\n0.649719656 1e-3 +2.50 4\n7 8 9 -1\n3 0 1 1\n")
    assert "property int instance\n" in text
    io.write(io.read(tmp_path / "o.ply"), tmp_path / "p.ply", labels=np.array([5, 6], np.int32), replace_field=True)
    assert list(io.read(tmp_path / "p.ply").fields["instance"]) == [5, 6]
