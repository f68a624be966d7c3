"""Every exit path: SIGINT, SIGTERM and SIGHUP at several points of segment, convert and evaluate leave
no file behind (temporary ones included), the input's sha256 unchanged, and the Unix exit status.

Each run is a real process; a small driver makes the process signal itself when it reaches the chosen
point (reading, computing, writing: after the data is in the temporary file, before it takes its name),
so the points are exact and the test does not depend on timing.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import plyfile
import pytest
from conftest import make_ply, sha256

LRGSEG = [sys.executable, "-c", "import sys; from lrgseg.cli import main; main(sys.argv[1:])"]


DRIVER = r"""
import contextlib, hashlib, io as text_io, json, os, signal, sys
import numpy as np
from lrgseg import cli, io
from lrgseg.evaluation import report
from lrgseg.pipeline import Segmenter

Segmenter.segment = lambda self, cloud, **kw: (cloud.xyz[:, 0] > cloud.xyz[:, 0].mean()).astype(np.int32)
TARGETS = {"read": [(io, "read"), (report, "read")], "compute": [(Segmenter, "segment")],
           "score": [(report, "evaluate_scan")], "write": [(os, "fsync")]}
points, argv = json.loads(sys.argv[1]), sys.argv[2:]
# a suite started in the background (nohup ... &) passes SIGINT on as ignored: restore what a terminal gives
signal.signal(signal.SIGINT, signal.default_int_handler)

def stop(function, signum):
    def wrapped(*args, **kwargs):
        os.kill(os.getpid(), signum)  # the handler runs at the next Python instruction, inside this call
        return function(*args, **kwargs)
    return wrapped

for point, signame in points:
    originals = [(owner, name, getattr(owner, name)) for owner, name in TARGETS[point]]
    for owner, name, original in originals:
        setattr(owner, name, stop(original, getattr(signal, signame)))
    err = text_io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            cli.main(argv)
    except SystemExit as exc:
        code = exc.code
    finally:
        for owner, name, original in originals:
            setattr(owner, name, original)
    print(json.dumps({"point": point, "signal": signame, "code": code, "stderr": err.getvalue(),
                      "files": sorted(os.listdir(".")),
                      "sha256": hashlib.sha256(open("scan.ply", "rb").read()).hexdigest()}), flush=True)
"""

COMMANDS = {
    "segment": (["segment", "scan.ply", "-o", "out.ply", "--field", "label", "-q"], ("read", "compute", "write")),
    "convert": (["convert", "scan.ply", "out.las", "-q"], ("read", "write")),
    "evaluate": (["evaluate", "scan.ply", "--gt-field", "gt", "--json", "out.json"], ("read", "score", "write")),
}
SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")


def _scan(path: Path) -> Path:
    make_ply(path, n=300, faces=False)
    data = plyfile.PlyData.read(str(path))
    v = data["vertex"].data
    new = np.empty(len(v), dtype=v.dtype.descr + [("gt", "i4"), ("instance", "i4")])
    for name in v.dtype.names:
        new[name] = v[name]
    new["gt"] = new["instance"] = (v["x"] > v["x"].mean()).astype(np.int32)
    plyfile.PlyData([plyfile.PlyElement.describe(new, "vertex")]).write(str(path))
    return path


@pytest.mark.parametrize("command", COMMANDS)
def test_a_signal_leaves_nothing_and_the_input_untouched(tmp_path: Path, command: str) -> None:
    """Each signal at each point of one command, run after run in one process (the exit status is the
    ``SystemExit`` code that the process would end with)."""
    src = _scan(tmp_path / "scan.ply")
    before = sha256(src)
    argv, points = COMMANDS[command]
    runs = [(point, signame) for point in points for signame in SIGNALS]
    done = subprocess.run(
        [sys.executable, "-c", DRIVER, json.dumps(runs), *argv],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    results = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    assert len(results) == len(runs), done.stderr
    for r in results:
        where = f"{r['signal']} at {r['point']}: {r['stderr']}"
        assert r["code"] == 128 + getattr(signal, r["signal"]), where
        errors = [line for line in r["stderr"].splitlines() if line.startswith("lrgseg: error: ")]
        assert len(errors) == 1 and ("interrupted" in errors[0] or r["signal"] in errors[0]), where
        assert "Traceback" not in r["stderr"], where
        assert r["files"] == ["scan.ply"], where  # no output, no temporary file
        assert r["sha256"] == before, where


@pytest.mark.parametrize("json_option", [[], ["--json"]])
def test_a_closed_stdout_ends_quietly(tmp_path: Path, json_option: list[str]) -> None:
    """``lrgseg info a b c | head -1``: no BrokenPipeError, nothing on stderr, the shell's 141.

    The reading end of the pipe is closed before lrgseg starts, so that its first write fails for sure."""
    files = [str(make_ply(tmp_path / f"s{k}.ply", n=100, faces=False)) for k in range(3)]
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        done = subprocess.run(
            [*LRGSEG, "info", *json_option, *files], stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=120
        )
    finally:
        os.close(write_end)
    assert done.returncode == 141 and done.stderr == "", done.stderr


BATCH_DRIVER = r"""
import os, signal, sys
from lrgseg import cli
from lrgseg.cli import segment
signame, argv = sys.argv[1], sys.argv[2:]
signal.signal(signal.SIGINT, signal.default_int_handler)
original, calls = segment._segment_file, []
def stopping(*args, **kwargs):  # this process's second file: the helper is busy with its own by then
    calls.append(1)
    if len(calls) == 2:
        os.kill(os.getpid(), getattr(signal, signame))
    return original(*args, **kwargs)
segment._segment_file = stopping
cli.main(argv)
"""


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_a_signal_stops_a_batch_and_its_helper(tmp_path: Path, signame: str) -> None:
    """A batch segmented side by side: the signal stops this process and the helper, leaves no
    temporary file and only complete outputs, and ends with one line and the signal's status."""
    inputs = [make_ply(tmp_path / f"s{k}.ply", n=3000, faces=False) for k in range(8)]
    argv = ["segment", *map(str, inputs), "-o", str(tmp_path / "out"), "--method", "smoothness", "-q"]
    done = subprocess.run(
        [sys.executable, "-c", BATCH_DRIVER, signame, *argv, "--workers", "2"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 128 + getattr(signal, signame), done.stderr
    assert done.stderr.splitlines() == [
        "lrgseg: error: " + ("interrupted" if signame == "SIGINT" else f"stopped by {signame}")
    ]
    for written in (tmp_path / "out").iterdir():
        assert written.suffix == ".ply" and len(plyfile.PlyData.read(str(written))["vertex"]) == 3000, written.name
