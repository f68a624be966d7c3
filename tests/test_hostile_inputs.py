"""The fuzz inventory: hostile but realistic command lines, one row each (issue 21).

Every row runs the command line in a folder holding only the files it made and checks what the
user must be able to rely on: the exit status, one ``lrgseg: error:`` line naming the problem (for
exit 2), no file left behind (temporary ones included), and every file that was there before
unchanged unless the row says the command writes it. A new format or option adds its rows here.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import warnings
from collections.abc import Callable
from pathlib import Path

import laspy
import numpy as np
import plyfile
import pytest
import torch
from conftest import make_las, make_ply, run, sha256

from lrgseg import io
from lrgseg.grow.models import bundled_model_path
from lrgseg.pipeline import Segmenter

LRGSEG = [sys.executable, "-c", "import sys; from lrgseg.cli import main; main(sys.argv[1:])"]


def _labelled_ply(path: Path, gt: np.ndarray | None = None) -> Path:
    """300 points with fields ``gt_instance`` and ``instance`` (two boxes each)."""
    make_ply(path, n=300, faces=False)
    data = plyfile.PlyData.read(str(path))
    v = data["vertex"].data
    split = (v["x"] > v["x"].mean()).astype(np.int32)
    new = np.empty(len(v), dtype=v.dtype.descr + [("gt_instance", "i4"), ("instance", "i4")])
    for name in v.dtype.names:
        new[name] = v[name]
    new["gt_instance"] = split if gt is None else gt
    new["instance"] = split
    plyfile.PlyData([plyfile.PlyElement.describe(new, "vertex")]).write(str(path))
    return path


def _las_with_extra(path: Path, values: np.ndarray) -> Path:
    las = laspy.read(make_las(path.with_name("base.las"), n=300))
    path.with_name("base.las").unlink()
    las.add_extra_dim(laspy.ExtraBytesParams(name="scan_id", type=np.uint64))
    las.scan_id = values
    las.write(str(path))
    return path


def _checkpoint(path: Path, change: Callable[[dict], None]) -> Path:
    payload = torch.load(bundled_model_path("default"), weights_only=True)
    change(payload)
    torch.save(payload, path)
    return path


def _nan_weight(payload: dict) -> None:
    name = next(k for k, v in payload["state_dict"].items() if v.is_floating_point())
    payload["state_dict"][name] = payload["state_dict"][name].clone()
    payload["state_dict"][name].view(-1)[0] = float("nan")


def _config(**values) -> Callable[[dict], None]:
    return lambda payload: payload["config"].update(values)


def _scan(tmp: Path) -> None:
    make_ply(tmp / "scan.ply", n=300, faces=False)


@dataclasses.dataclass
class Case:
    name: str
    make: Callable[[Path], object]  #: makes the row's files in the (empty) working folder
    argv: list[str]
    code: int = 2
    message: str = ""  #: words of the error line (exit 2) or of a warning line (exit 0)
    writes: tuple[str, ...] = ()  #: files the command may create or replace
    computes: bool | None = None  #: whether segmenting may start (None: not checked)
    real_segment: bool = False  #: run the real segmenter (checkpoint rows) instead of a stand-in
    during: Callable[[Path], None] | None = None  #: run while the (stand-in) segmenter computes
    expect: dict[str, bytes] = dataclasses.field(default_factory=dict)  #: file -> its bytes afterwards


def _mkdir_ro(tmp: Path) -> None:
    _labelled_ply(tmp / "tab.ply")
    (tmp / "ro").mkdir(mode=0o500)


LONG = "n" * 252 + ".ply"  # 256 bytes: one over the limit
NEAR = "n" * 246 + ".ply"  # 250 bytes: fits, but its temporary ".NAME.XXXXXXXX.part" would not

CASES = [
    # 1-2: an output is never an input, and two inputs never share an output
    Case(
        "batch input overwritten",
        lambda t: (_scan(t), make_ply(t / "scan.lrgseg.ply", n=300, faces=False)),
        ["segment", "scan.ply", "scan.lrgseg.ply", "--force"],
        message="is an input of this run",
        computes=False,
    ),
    Case(
        "copc and laz share an output",
        lambda t: (make_las(t / "s.copc.laz", n=300), make_las(t / "s.laz", n=300)),
        ["segment", "s.copc.laz", "s.laz"],
        message="would both be written",
        computes=False,
    ),
    Case(
        "same input twice", _scan, ["segment", "scan.ply", "scan.ply"], message="would both be written", computes=False
    ),
    Case(
        "two folders' scan.ply into one -o folder",
        lambda t: [
            make_ply(Path(t, d, "scan.ply"), n=300, faces=False) for d in ("a", "b") if Path(t, d).mkdir() is None
        ],
        ["segment", "a/scan.ply", "b/scan.ply", "-o", "out"],
        message="would both be written",
        computes=False,
    ),
    Case(
        "-o is the input",
        _scan,
        ["segment", "scan.ply", "-o", "scan.ply", "--force"],
        message="is an input of this run",
    ),
    Case(
        "convert onto its input through a link",
        lambda t: (_scan(t), os.symlink("scan.ply", t / "l.ply")),
        ["convert", "scan.ply", "l.ply", "--force"],
        message="is an input of this run",
    ),
    # 3, 10: evaluate's reports follow the same rules
    Case(
        "evaluate --json onto the scan",
        lambda t: _labelled_ply(t / "tab.ply"),
        ["evaluate", "tab.ply", "--gt-field", "gt_instance", "--json", "tab.ply"],
        message="is an input of this run",
    ),
    Case(
        "evaluate --csv over a file",
        lambda t: (_labelled_ply(t / "tab.ply"), (t / "r.csv").write_text("keep")),
        ["evaluate", "tab.ply", "--gt-field", "gt_instance", "--csv", "r.csv"],
        message="r.csv: already exists",
    ),
    Case(
        "evaluate --preview over a file",
        lambda t: (_labelled_ply(t / "tab.ply"), (t / "p.png").write_text("k")),
        ["evaluate", "tab.ply", "--gt-field", "gt_instance", "--preview", "p.png"],
        message="p.png: already exists",
    ),
    Case(
        "evaluate --json and --csv the same file",
        lambda t: _labelled_ply(t / "tab.ply"),
        ["evaluate", "tab.ply", "--gt-field", "gt_instance", "--json", "r.txt", "--csv", "r.txt"],
        message="would both be written",
    ),
    Case(
        "evaluate --json --force replaces",
        lambda t: (_labelled_ply(t / "tab.ply"), (t / "r.json").write_text("x")),
        ["evaluate", "tab.ply", "--gt-field", "gt_instance", "--json", "r.json", "--force"],
        code=0,
        writes=("r.json",),
    ),
    Case(
        "evaluate --json into a missing folder",
        lambda t: _labelled_ply(t / "tab.ply"),
        ["evaluate", "tab.ply", "--gt-field", "gt_instance", "--json", "no/r.json"],
        message="does not exist",
    ),
    Case(
        "evaluate --json into a read-only folder",
        _mkdir_ro,
        ["evaluate", "tab.ply", "--gt-field", "gt_instance", "--json", "ro/r.json"],
        message="is not writable",
    ),
    # 4: a label never replaces coordinates or colour, in any format
    *(
        Case(
            f"--field {field} on {ext}",
            (lambda e: lambda t: _convert_scan(t, e))(ext),
            ["segment", f"scan{ext}", "--field", field, "--force"],
            message=f"--field {field!r}",
            computes=False,
        )
        for field, ext in [
            ("x", ".ply"),
            ("Z", ".las"),
            ("xyz", ".npz"),
            ("points", ".npz"),
            ("red", ".ply"),
            ("rgb", ".npz"),
            ("y", ".txt"),
            ("x", ".npy"),
        ]
    ),
    # 5: a file that appears while lrgseg works is not replaced without --force
    Case(
        "another run wrote the output meanwhile",
        _scan,
        ["segment", "scan.ply", "-q"],
        message="scan.lrgseg.ply: already exists",
        writes=("scan.lrgseg.ply",),
        during=lambda t: (t / "scan.lrgseg.ply").write_bytes(b"the other run"),
        expect={"scan.lrgseg.ply": b"the other run"},
    ),
    Case(
        "a dangling link at -o",
        lambda t: (_scan(t), os.symlink("gone.ply", t / "out.ply")),
        ["segment", "scan.ply", "-o", "out.ply"],
        message="a link to a missing file",
    ),
    # 8: a field type the output cannot hold is refused before computing, or narrowed with a warning
    Case(
        "uint64 beyond 32 bits to PLY",
        lambda t: _las_with_extra(t / "t.las", np.arange(300, dtype=np.uint64) << 40),
        ["segment", "t.las", "-o", "t.ply"],
        message="'scan_id' holds uint64 values beyond 32 bits",
        computes=False,
    ),
    Case(
        "convert uint64 beyond 32 bits to PLY",
        lambda t: _las_with_extra(t / "t.las", np.arange(300, dtype=np.uint64) << 40),
        ["convert", "t.las", "t.ply"],
        message="beyond 32 bits",
    ),
    Case(
        "small uint64 to PLY is narrowed",
        lambda t: _las_with_extra(t / "t.las", np.arange(300, dtype=np.uint64)),
        ["convert", "t.las", "t.ply", "-q"],
        code=0,
        message="written as PLY int32",
        writes=("t.ply",),
    ),
    # 9, 13: a damaged checkpoint is named, never half-used
    *(
        Case(
            f"checkpoint {what}",
            (lambda c: lambda t: (_scan(t), _checkpoint(t / "bad.pt", c)))(change),
            ["segment", "scan.ply", "--model", "bad.pt", "-q"],
            message=words,
            real_segment=True,
        )
        for what, change, words in [
            ("without state_dict", lambda p: p.pop("state_dict"), "'state_dict' is missing"),
            ("config not a dict", lambda p: p.update(config=[1, 2]), "'config' is a list, not a dict"),
            ("reach 0", _config(reach=0), "'reach' = 0: must be an integer >= 1"),
            ("inlier_points 0", _config(inlier_points=0), "'inlier_points' = 0"),
            ("prior 1", _config(add_prior=1.0), "'add_prior' = 1.0"),
            ("skip layer past the end", _config(skip_layer=9), "'skip_layer' = 9"),
            ("widths not a list", _config(encoder_widths=64), "'encoder_widths' = 64"),
            ("weight not a tensor", lambda p: p["state_dict"].update({"head.w": [1.0]}), "is a list, not a tensor"),
            ("meta not a dict", lambda p: p.update(meta="x"), "'meta' is a str"),
            ("NaN weights", _nan_weight, "NaN or infinite values"),
        ]
    ),
    # 15: whatever lrgseg writes it reads back by name: a labelled file is refused for segmenting again
    *(
        Case(
            f"labelled {ext} segmented again",
            (lambda e: lambda t: _labelled(t, e))(ext),
            ["segment", f"lab{ext}", "-o", f"again{ext}"],
            message="already has a field 'instance'",
            computes=False,
        )
        for ext in (".npy", ".pts", ".txt", ".xyz", ".npz", ".ply", ".las")
    ),
    Case(
        "evaluate finds the label of a labelled .pts",
        lambda t: _labelled(t, ".pts"),
        ["evaluate", "lab.pts", "--gt-field", "instance", "--pred-field", "instance", "lab.pts"],
        code=0,
    ),
    # 16: convert says what the target cannot keep, and keeps the CRS where it can
    Case(
        "LAS to PLY names what is lost",
        lambda t: make_las(t / "m.las", point_format=3, version="1.2", n=300),
        ["convert", "m.las", "m.ply", "-q"],
        code=0,
        message="PLY cannot keep the header's system and software",
        writes=("m.ply",),
    ),
    Case(
        "LAS to TXT names the header",
        lambda t: make_las(t / "m.las", point_format=3, version="1.2", n=300),
        ["convert", "m.las", "m.txt", "-q"],
        code=0,
        message="TXT cannot keep the LAS 1.2 point format 3 header (scales, offsets, names); the CRS (EPSG:32632",
        writes=("m.txt",),
    ),
    Case(
        "LAS to NPZ names the VLRs",
        lambda t: make_las(t / "m.las", n=300),
        ["convert", "m.las", "m.npz", "-q"],
        code=0,
        message="1 VLR(s) (lrgseg_test/7); 1 EVLR(s)",
        writes=("m.npz",),
    ),
    Case(
        "PLY colour to LAS is scaled, and says so",
        lambda t: make_ply(t / "c.ply", n=300, faces=False),
        ["convert", "c.ply", "c.las", "-q"],
        code=0,
        message="8-bit values x 257",
        writes=("c.las",),
    ),
    *(
        Case(
            f"PLY with a damaged lrgseg_las comment ({what})",
            (lambda c: lambda t: _ply_with_comment(t, c))(comment),
            ["convert", "c.ply", "c.las", "-q"],
            code=0,
            message="colour written as 16-bit LAS colour",
            writes=("c.las",),
        )
        for what, comment in [
            ("not JSON", "lrgseg_las {oops"),
            (
                "a float point format",
                'lrgseg_las {"version": "1.2", "point_format": 3.0, "scales": [1, 1, 1], '
                '"offsets": [0, 0, 0], "crs_wkt": null, "colour_bits": 8}',
            ),
            ("a list", "lrgseg_las [1, 2]"),
        ]
    ),
    # minor: a header that undercounts, a voxel far too small, messages in users' words
    Case(
        "LAS header counts fewer points",
        lambda t: _undercounted(t),
        ["info", "short.las"],
        code=0,
        message="its header counts 500 points but the file holds 600",
    ),
    Case(
        "voxel far smaller than the spacing",
        _scan,
        ["segment", "scan.ply", "--voxel-size", "1e-5", "-q", "--method", "smoothness"],
        code=0,
        message="no neighbour within one 1e-05 voxel",
        writes=("scan.lrgseg.ply",),
        real_segment=True,
    ),
    Case(
        "LAZ whose extended VLR is cut off",
        lambda t: (t / "cut.laz").write_bytes(make_las(t / "full.laz", n=300).read_bytes()[:-40]),
        ["convert", "cut.laz", "out.las"],
        message="cut.laz: LAS file is truncated: its extended VLR 1 of 1 ends at byte",
    ),
    Case(
        "random bytes as .npy",
        lambda t: (t / "r.npy").write_bytes(bytes(range(256)) * 2),
        ["info", "r.npy"],
        message="r.npy: not a NumPy .npy file",
    ),
    Case(
        "ragged text",
        lambda t: (t / "r.txt").write_text("1 2 3\n4 5\n"),
        ["info", "r.txt"],
        message="line 2 has 2 columns, the first row 3",
    ),
    Case(
        "--model Default",
        _scan,
        ["segment", "scan.ply", "--model", "Default"],
        message="(bundled: default, rgbd, rooms)",
    ),
    Case("a FIFO as input", lambda t: os.mkfifo(t / "f.ply"), ["info", "f.ply"], message="is not a regular file"),
    # 11: names the file system cannot take
    Case(
        "output name over 255 bytes",
        _scan,
        ["segment", "scan.ply", "-o", LONG],
        message="file name too long",
        computes=False,
    ),
    Case(
        "report name over 255 bytes",
        lambda t: _labelled_ply(t / "tab.ply"),
        ["evaluate", "tab.ply", "--gt-field", "gt_instance", "--json", "j" * 260],
        message="file name too long",
    ),
    Case("output name of 250 bytes", _scan, ["segment", "scan.ply", "-o", NEAR, "-q"], code=0, writes=(NEAR,)),
]


def _labelled(tmp: Path, ext: str) -> None:
    """``lab{ext}``: a scan with an ``instance`` label written by lrgseg (a plain table for .npy/.pts/.txt)."""
    xyz = make_ply(tmp / "base.ply", n=300, faces=False)
    cloud = io.read(xyz)
    if ext in (".npy", ".pts", ".txt", ".xyz"):
        table = cloud.xyz if ext != ".pts" else np.hstack([cloud.xyz, np.zeros((300, 1))])
        if ext == ".npy":
            np.save(tmp / "base.npy", table)
        else:
            np.savetxt(tmp / f"base{ext}", table, header="300" if ext == ".pts" else "", comments="")
        cloud = io.read(tmp / f"base{ext}")
        (tmp / f"base{ext}").unlink()
    io.write(cloud, tmp / f"lab{ext}", labels=(cloud.xyz[:, 0] > cloud.xyz[:, 0].mean()).astype(np.int32))
    (tmp / "base.ply").unlink()


def _ply_with_comment(tmp: Path, comment: str) -> None:
    data = plyfile.PlyData.read(str(make_ply(tmp / "base.ply", n=300, faces=False)))
    data.comments = [comment]
    data.write(str(tmp / "c.ply"))
    (tmp / "base.ply").unlink()


def _undercounted(tmp: Path) -> None:
    """A LAS 1.2 file of 600 records whose header counts 500."""
    raw = bytearray(make_las(tmp / "full.las", point_format=3, version="1.2").read_bytes())
    raw[107:111] = (500).to_bytes(4, "little")  # legacy point count
    (tmp / "short.las").write_bytes(bytes(raw))
    (tmp / "full.las").unlink()


def _convert_scan(tmp: Path, ext: str) -> None:
    io.write(io.read(make_ply(tmp / "base.ply", n=300, faces=False)), tmp / f"scan{ext}")
    (tmp / "base.ply").unlink()


def _snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): (sha256(p) if p.is_file() else "") for p in folder.rglob("*")}


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_hostile_command_line(case: Case, tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    case.make(tmp_path)
    if case.name.endswith("read-only folder") and os.geteuid() == 0:  # root writes anywhere: see what a user sees
        real_access = os.access
        monkeypatch.setattr(os, "access", lambda p, m, **k: False if Path(p).name == "ro" else real_access(p, m))
    calls = []
    if not case.real_segment:

        def stand_in(self, cloud, colors=None, **kwargs):
            calls.append(kwargs)
            if case.during is not None:
                case.during(tmp_path)
            return (cloud.xyz[:, 0] > cloud.xyz[:, 0].mean()).astype(np.int32)

        monkeypatch.setattr(Segmenter, "segment", stand_in)
    before = _snapshot(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code, _, err = run(capsys, *case.argv)
    assert code == case.code, err
    errors = [line for line in err.splitlines() if line.startswith("lrgseg: error: ")]
    if case.code == 2:
        assert len(errors) == 1 and case.message in errors[0], err
        assert "Traceback" not in err
    else:
        assert errors == [] and case.message in err, err
    after = _snapshot(tmp_path)
    assert not [name for name in after if name.endswith(".part")], after
    changed = {name for name in set(before) | set(after) if before.get(name) != after.get(name)}
    assert changed <= set(case.writes), changed
    for name, data in case.expect.items():
        assert (tmp_path / name).read_bytes() == data
    if case.computes is False:
        assert calls == []


@pytest.mark.parametrize("option", ["--json", "--csv", "--preview"])
def test_a_full_disk_leaves_no_report(tmp_path: Path, option: str) -> None:
    """Writes fail past 100 bytes (RLIMIT_FSIZE, as on a full disk): exit 2, one line, no 0-byte file."""
    import resource
    import signal
    import subprocess

    _labelled_ply(tmp_path / "tab.ply")
    before = _snapshot(tmp_path)
    name = {"--json": "r.json", "--csv": "r.csv", "--preview": "r.png"}[option]

    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a failed write, not a killed process
        resource.setrlimit(resource.RLIMIT_FSIZE, (100, 100))

    done = subprocess.run(
        [*LRGSEG, "evaluate", "tab.ply", "--gt-field", "gt_instance", option, name],
        cwd=tmp_path,
        preexec_fn=limit,
        capture_output=True,
        text=True,
        timeout=120,
    )
    errors = [line for line in done.stderr.splitlines() if line.startswith("lrgseg: error: ")]
    assert done.returncode == 2 and len(errors) == 1 and f"{name}: cannot write" in errors[0], done.stderr
    assert _snapshot(tmp_path) == before


def test_two_runs_racing_for_one_output(tmp_path: Path) -> None:
    """Two real runs with the same output and no --force: one writes it, the other exits 2 (at its start
    or at the end of its write), and the file is one run's complete output, never a mix."""
    import subprocess

    make_las(tmp_path / "a.las", n=3000)
    runs = [
        subprocess.Popen(
            [*LRGSEG, "convert", "a.las", "out.ply", "-q"], cwd=tmp_path, stderr=subprocess.PIPE, text=True
        )
        for _ in range(2)
    ]
    results = sorted((run.wait(timeout=120), run.stderr.read()) for run in runs)
    assert [code for code, _ in results] == [0, 2], results
    assert "out.ply: already exists" in results[1][1]
    assert len(io.read(tmp_path / "out.ply")) == 3000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.las", "out.ply"]
