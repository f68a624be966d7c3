"""plugins/pdal/pipeline.json in a real PDAL pipeline (skipped where PDAL's Python package is absent:
no PDAL build installs on the CI machine, see plugins/pdal/README.md)."""

from __future__ import annotations

import json
from pathlib import Path

import laspy
import numpy as np
import pytest
from conftest import make_las, run

from lrgseg import io

pdal = pytest.importorskip("pdal", reason="PDAL's Python package is not installed (see plugins/pdal/README.md)")

PDAL_DIR = Path(__file__).resolve().parents[1] / "plugins" / "pdal"


def test_pipeline_json_runs_in_pdal_and_matches_the_cli(tmp_path: Path, capsys) -> None:
    src = make_las(tmp_path / "tile.las")
    stages = json.loads((PDAL_DIR / "pipeline.json").read_text())["pipeline"]
    reader, python, writer = stages
    reader["filename"] = str(src)
    python["script"] = str(PDAL_DIR / python["script"])
    args = json.loads(python["pdalargs"])
    python["pdalargs"] = json.dumps({**args, "method": "normal", "voxel_size": 0.2})
    writer["filename"] = str(tmp_path / "pdal.laz")
    try:
        pdal.Pipeline(json.dumps({"pipeline": stages})).execute()
    except RuntimeError as exc:
        if "filters.python" in str(exc):
            pytest.skip(f"PDAL has no filters.python plugin here: {exc}")
        raise
    labels = np.asarray(laspy.read(tmp_path / "pdal.laz")[args["field"]])
    code, _, err = run(
        capsys,
        "segment",
        src,
        "-o",
        tmp_path / "cli.las",
        "--field",
        args["field"],
        "--method",
        "normal",
        "--voxel-size",
        "0.2",
        "-q",
    )
    assert code == 0, err
    assert labels.dtype == np.int64
    np.testing.assert_array_equal(labels, io.read(tmp_path / "cli.las").fields[args["field"]])
