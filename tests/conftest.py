"""Shared fixtures: the optional ../shared/data folder, small synthetic clouds and generated files."""

from __future__ import annotations

import hashlib
from pathlib import Path

import laspy
import numpy as np
import plyfile
import pytest
from laspy.vlrs.vlrlist import VLRList

from lrgseg import cli
from lrgseg.cloud import PointCloud

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"

# A projected CRS (UTM 32N) as OGC WKT, for files at UTM-sized coordinates.
UTM32N_WKT = (
    'PROJCS["WGS 84 / UTM zone 32N",GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,298.257223563]],'
    'PRIMEM["Greenwich",0],UNIT["degree",0.0174532925199433]],PROJECTION["Transverse_Mercator"],'
    'PARAMETER["latitude_of_origin",0],PARAMETER["central_meridian",9],PARAMETER["scale_factor",0.9996],'
    'PARAMETER["false_easting",500000],PARAMETER["false_northing",0],UNIT["metre",1],AUTHORITY["EPSG","32632"]]'
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests that need ``../shared/data`` carry the ``data`` marker; where the folder is absent (a
    user's clone) they are deselected, so the summary counts them instead of skipping them silently."""
    needs = [item for item in items if "shared_data" in getattr(item, "fixturenames", ())]
    for item in needs:
        item.add_marker(pytest.mark.data)
    if needs and not SHARED_DATA.is_dir():
        config.hook.pytest_deselected(items=needs)
        items[:] = [item for item in items if item not in needs]


@pytest.fixture
def shared_data() -> Path:
    """``../shared/data`` next to the repository; the test is skipped where it is absent (a user's clone)."""
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is not available")
    return SHARED_DATA


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def run(capsys: pytest.CaptureFixture, *args: str) -> tuple[int, str, str]:
    """Run the console script in-process; returns (exit status, stdout, stderr)."""
    with pytest.raises(SystemExit) as exc:
        cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return exc.value.code, out, err


def one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("lrgseg: error: "), err
    return lines[0]


def two_boxes(n: int = 2000, seed: int = 0, origin=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Points on the surfaces of two separated boxes (float64) and 0-255 colours, one colour per box."""
    rng = np.random.default_rng(seed)
    half = n // 2
    pts = []
    for k, centre in enumerate(([0.0, 0.0, 0.5], [3.0, 0.0, 0.5])):
        p = rng.uniform(-0.5, 0.5, (half if k == 0 else n - half, 3))
        axis = rng.integers(0, 3, len(p))
        p[np.arange(len(p)), axis] = np.sign(p[np.arange(len(p)), axis]) * 0.5
        pts.append(p + centre)
    xyz = np.concatenate(pts) + np.asarray(origin, dtype=np.float64)
    colors = np.concatenate([np.tile([200, 30, 30], (half, 1)), np.tile([30, 30, 200], (n - half, 1))])
    return xyz, colors.astype(np.uint8)


@pytest.fixture
def small_cloud() -> PointCloud:
    """2,000 coloured points on two boxes, with intensity, as an in-memory cloud (no file)."""
    xyz, colors = two_boxes()
    return PointCloud.from_arrays(xyz, colors=colors, intensity=np.linspace(0, 1, len(xyz)))


def make_ply(
    path: Path, *, encoding: str = "binary_little_endian", n: int = 500, double: bool = True, faces: bool = True
) -> Path:
    """A PLY with float64 (or float32) x/y/z, uchar colour, float normals, a face element, comments, obj_info."""
    xyz, colors = two_boxes(n, origin=(500000.0, 5000000.0, 10.0) if double else (0, 0, 0))
    ftype = "f8" if double else "f4"
    vertex = np.empty(
        n,
        dtype=[
            ("x", ftype),
            ("y", ftype),
            ("z", ftype),
            ("nx", "f4"),
            ("ny", "f4"),
            ("nz", "f4"),
            ("red", "u1"),
            ("green", "u1"),
            ("blue", "u1"),
            ("quality", "i2"),
        ],
    )
    for k, c in enumerate("xyz"):
        vertex[c] = xyz[:, k]
    vertex["nx"], vertex["ny"], vertex["nz"] = 0.0, 0.0, 1.0
    vertex["red"], vertex["green"], vertex["blue"] = colors.T
    vertex["quality"] = np.arange(n) % 300 - 100
    elements = [plyfile.PlyElement.describe(vertex, "vertex")]
    if faces:
        tri = np.empty(n // 3, dtype=[("vertex_indices", "i4", (3,))])
        tri["vertex_indices"] = np.arange(n // 3 * 3).reshape(-1, 3)
        elements.append(plyfile.PlyElement.describe(tri, "face"))
    order = {"ascii": "=", "binary_little_endian": "<", "binary_big_endian": ">"}[encoding]
    plyfile.PlyData(
        elements,
        text=encoding == "ascii",
        byte_order=order,
        comments=["made by lrgseg tests"],
        obj_info=["scanner synthetic"],
    ).write(str(path))
    return path


def make_las(
    path: Path,
    *,
    point_format: int = 7,
    version: str = "1.4",
    n: int = 600,
    northing: float = 5_000_000.0,
    crs: bool = True,
    evlr: bool = True,
    color_bits: int = 16,
) -> Path:
    """A LAS/LAZ tile at UTM-sized coordinates with every dimension filled, a WKT CRS VLR and an EVLR (1.4)."""
    header = laspy.LasHeader(point_format=point_format, version=version)
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([500000.0, northing, 0.0])
    header.system_identifier = "lrgseg tests"
    if crs:
        header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(UTM32N_WKT))
        if header.point_format.id >= 6:
            header.global_encoding.wkt = True
    header.vlrs.append(laspy.VLR("lrgseg_test", 7, "a custom vlr", b"hello vlr"))
    las = laspy.LasData(header)
    xyz, colors = two_boxes(n, origin=(500000.0, northing, 20.0))
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rng = np.random.default_rng(1)
    las.intensity = rng.integers(0, 65535, n)
    las.classification = rng.integers(0, 20, n)
    las.return_number = np.ones(n, np.uint8)
    las.number_of_returns = np.ones(n, np.uint8)
    las.point_source_id = np.full(n, 12, np.uint16)
    if "gps_time" in las.point_format.dimension_names:
        las.gps_time = np.linspace(1e8, 1e8 + 10, n)
    if "red" in las.point_format.dimension_names:
        scale = 257 if color_bits == 16 else 1
        las.red, las.green, las.blue = (colors.astype(np.uint16) * scale).T
        if color_bits == 16:
            las.red[::7] += 1  # genuinely 16-bit values
    if "nir" in las.point_format.dimension_names:
        las.nir = rng.integers(0, 65535, n)
    if evlr and header.version.minor >= 4:
        las.evlrs = VLRList([laspy.VLR("lrgseg_test", 9, "a custom evlr", b"hello evlr" * 10)])
    las.write(str(path))
    return path
