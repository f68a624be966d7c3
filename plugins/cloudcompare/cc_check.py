"""Ask CloudCompare itself which scalar fields it loads from a file (headless, no display needed).

CloudCompare's command-line mode opens the file and exports it to semicolon-separated ASCII with a
header line (``//X;Y;Z;R;G;B;instance``); every column after the coordinates, colours and normals is
a scalar field CloudCompare created. Qt's ``offscreen`` platform replaces a display, so this runs on
servers and in CI without X or xvfb.

    python plugins/cloudcompare/cc_check.py scan.lrgseg.ply
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

NOT_SCALAR = {"X", "Y", "Z", "R", "G", "B", "A", "Nx", "Ny", "Nz"}


def find_cloudcompare() -> str | None:
    """The CloudCompare executable on PATH (Debian: ``CloudCompare``; some builds: ``cloudcompare``)."""
    return shutil.which("CloudCompare") or shutil.which("cloudcompare")


def run_cloudcompare(args: list[str], timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``CloudCompare -SILENT ARGS`` headless; raise RuntimeError with its log when it fails."""
    exe = find_cloudcompare()
    if exe is None:
        raise RuntimeError("CloudCompare is not installed (Debian/Ubuntu: apt-get install cloudcompare)")
    env = dict(os.environ)
    if not env.get("DISPLAY"):
        env.setdefault("QT_QPA_PLATFORM", "offscreen")
    proc = subprocess.run(
        [exe, "-SILENT", *args], capture_output=True, text=True, timeout=timeout, env=env, check=False
    )
    if proc.returncode != 0:
        log = (proc.stdout + proc.stderr).strip().splitlines()
        reasons = [line for line in log if line.startswith("[Load]") or "command" in line.lower()] or log[-5:]
        raise RuntimeError(f"CloudCompare failed (exit {proc.returncode}): " + " | ".join(reasons))
    return proc


def export(src: str | os.PathLike, dst: str | os.PathLike, fmt: str = "ASC") -> Path:
    """Open ``src`` in CloudCompare and save it as ``dst`` in its format ``fmt`` (ASC, PLY, ...)."""
    dst = Path(dst)
    args = ["-AUTO_SAVE", "OFF", "-O", "-GLOBAL_SHIFT", "AUTO", str(src), "-C_EXPORT_FMT", fmt.upper()]
    if fmt.upper() == "ASC":
        args += ["-ADD_HEADER", "-SEP", "SEMICOLON", "-PREC", "12"]
    run_cloudcompare(args + ["-NO_TIMESTAMP", "-SAVE_CLOUDS", "FILE", str(dst)])
    if not dst.is_file():
        raise RuntimeError(f"CloudCompare reported success but wrote no {dst}")
    return dst


def read_ascii_export(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Columns of a CloudCompare ASCII export written by :func:`export`, by header name."""
    with open(path, encoding="utf-8") as f:
        names = f.readline().lstrip("/").strip().split(";")
    table = np.loadtxt(path, delimiter=";", skiprows=1, ndmin=2)
    return {name: table[:, k] for k, name in enumerate(names)}


def scalar_fields(src: str | os.PathLike) -> dict[str, np.ndarray]:
    """The scalar fields CloudCompare creates when it opens ``src``, by CloudCompare's name for them."""
    with tempfile.TemporaryDirectory() as tmp:
        columns = read_ascii_export(export(src, Path(tmp) / "export.asc"))
    return {name: values for name, values in columns.items() if name not in NOT_SCALAR}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="List the scalar fields CloudCompare loads from a point cloud file.")
    parser.add_argument("file", type=Path)
    args = parser.parse_args(argv)
    try:
        fields = scalar_fields(args.file)
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        print(f"{args.file}: {exc}", file=sys.stderr)
        return 2
    if not fields:
        print(
            f"{args.file}: CloudCompare loaded no scalar field. For PLY, name the label property so that it "
            "contains 'scal' (lrgseg segment --field scalar_instance) or add it in the GUI's PLY dialog."
        )
        return 1
    for name, values in fields.items():
        ids = np.unique(values[values >= 0])
        print(
            f"{name}: {len(values)} points, {len(ids)} distinct non-negative values, {int((values < 0).sum())} negative"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
