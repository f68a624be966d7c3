"""Property tests of the readers and writers (hypothesis): random clouds of every format and field type
round-trip by name, and random truncations and byte flips of valid files give exit 2 (or, where the
damage leaves a valid file, 0), never a traceback, a file left behind or a changed input."""

from __future__ import annotations

import contextlib
import hashlib
import io as text_io
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import make_las, make_ply
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from lrgseg import cli, io
from lrgseg.cloud import PointCloud

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FORMATS = (".ply", ".las", ".laz", ".npy", ".npz", ".txt", ".pts")
# PLY narrows 64-bit integers that fit 32 bits; text holds any value below 2**53 exactly
FIELD_TYPES = ("u1", "i1", "u2", "i2", "u4", "i4", "i8", "u8", "f4", "f8")


@st.composite
def clouds(draw) -> tuple[PointCloud, np.ndarray]:
    """A cloud of 1-40 points with one extra field of a random type, and labels for it."""
    n = draw(st.integers(1, 40))
    # coordinates on a 1/1024 grid near UTM values: exact in float64, and on LAS's 0.001 m grid
    steps = draw(hnp.arrays(np.int64, (n, 3), elements=st.integers(-10_000, 10_000)))
    xyz = steps.astype(np.float64) * 0.001 + [500_000.0, 5_000_000.0, 10.0]
    dtype = np.dtype(draw(st.sampled_from(FIELD_TYPES)))
    if dtype.kind == "f":
        elements = st.floats(width=dtype.itemsize * 8, allow_nan=False, allow_infinity=False)
    else:
        info = np.iinfo(np.int32 if dtype == np.int64 else np.uint32 if dtype == np.uint64 else dtype)
        elements = st.integers(int(info.min), int(info.max))
    extra = draw(hnp.arrays(dtype, n, elements=elements))
    labels = draw(hnp.arrays(np.int32, n, elements=st.integers(-1, 2**31 - 1)))
    return PointCloud.from_arrays(xyz, quality=extra), labels


@SETTINGS
@given(data=clouds(), ext=st.sampled_from(FORMATS))
def test_random_clouds_round_trip_by_name(data, ext: str) -> None:
    cloud, labels = data
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # quantisation and narrowing notes
        first = Path(tmp) / f"a{ext}"
        io.write(cloud, first, labels=labels, field="label")
        back = io.read(first)
        tolerance = 0.0005 if ext in (".las", ".laz") else 0.0  # LAS stores integers on its scale grid
        assert np.allclose(back.xyz, cloud.xyz, rtol=0, atol=tolerance)
        assert np.array_equal(back.fields["label"], labels)
        assert np.array_equal(back.fields["quality"], cloud.fields["quality"])
        # the same format again: lrgseg reads its own output, refuses its label, and copies the rest exactly
        with pytest.raises(io.OutputError, match="already has a field 'label'"):
            io.write(back, Path(tmp) / f"b{ext}", labels=labels, field="label")
        again = Path(tmp) / f"b{ext}"
        io.write(back, again, labels=labels[::-1].copy(), field="label2")
        twice = io.read(again)
        assert np.array_equal(twice.xyz, back.xyz)
        assert all(np.array_equal(twice.fields[k], v) for k, v in back.fields.items())
        assert np.array_equal(twice.fields["label2"], labels[::-1])


def _valid_files(folder: Path) -> dict[str, bytes]:
    folder.mkdir(exist_ok=True)
    cloud = io.read(make_ply(folder / "s.ply", n=60, faces=False))
    files = {
        "s.ply": (folder / "s.ply").read_bytes(),
        "a.ply": make_ply(folder / "a.ply", n=60, encoding="ascii", faces=False).read_bytes(),
        "s.las": make_las(folder / "s.las", n=60).read_bytes(),
        "s.laz": make_las(folder / "s.laz", n=60).read_bytes(),
    }
    for ext in (".npy", ".npz", ".txt", ".pts"):
        io.write(cloud, folder / f"s{ext}")
        files[f"s{ext}"] = (folder / f"s{ext}").read_bytes()
    return files


with tempfile.TemporaryDirectory(prefix="lrgseg-valid-") as _folder:  # the bytes are kept, not the files
    VALID = _valid_files(Path(_folder))
BINARY = ("s.ply", "s.las", "s.laz", "s.npy", "s.npz")


def _convert(data: bytes, name: str) -> tuple[int, str, list[str], bool]:
    """Run ``lrgseg convert`` on ``data``: exit status, stderr, files afterwards, input unchanged."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / name
        src.write_bytes(data)
        target = Path(tmp) / ("out.npz" if not name.endswith(".npz") else "out.ply")
        err = text_io.StringIO()
        with (
            contextlib.redirect_stderr(err),
            contextlib.redirect_stdout(text_io.StringIO()),
            warnings.catch_warnings(),
            pytest.raises(SystemExit) as exit_,
        ):
            warnings.simplefilter("ignore")
            cli.main(["convert", str(src), str(target), "-q"])
        same = hashlib.sha256(src.read_bytes()).digest() == hashlib.sha256(data).digest()
        return exit_.value.code, err.getvalue(), sorted(p.name for p in Path(tmp).iterdir()), same


def _check(code: int, err: str, files: list[str], same: bool, name: str) -> None:
    assert code in (0, 2), err
    assert same
    if code == 2:
        assert len(err.splitlines()) == 1 and err.startswith("lrgseg: error: "), err
        assert files == [name]  # nothing written, no temporary file


@SETTINGS
@given(name=st.sampled_from(sorted(VALID)), cut=st.floats(0.0, 0.999))
def test_truncated_files(name: str, cut: float) -> None:
    data = VALID[name]
    code, err, files, same = _convert(data[: int(len(data) * cut)], name)
    _check(code, err, files, same, name)
    if name in BINARY:
        assert code == 2, f"{name} cut at {cut:.3f} was accepted"


@SETTINGS
@given(name=st.sampled_from(sorted(VALID)), where=st.floats(0.0, 0.999), value=st.integers(0, 255))
@example(name="s.las", where=0.958, value=6)  # an EVLR claiming 25 GB: laspy ran out of memory reading it
def test_flipped_bytes(name: str, where: float, value: int) -> None:
    data = bytearray(VALID[name])
    data[int(len(data) * where)] = value
    _check(*_convert(bytes(data), name), name)
