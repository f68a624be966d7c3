"""``lrgseg models``: the bundled networks and the settings each carries (the defaults it brings)."""

from __future__ import annotations

import json
from typing import Annotated

import typer

from lrgseg.cli.common import app, guarded
from lrgseg.grow.models import BUNDLED_MODELS, load_model

#: the carried settings a user meets as options or behaviour, in the order shown
SHOWN = ("normal_reach", "normals_k", "min_points", "join_min_points", "colour_scale", "reach")
PURPOSE = {
    "default": "laser-scanned rooms, outdoor LiDAR, synthetic scenes",
    "rgbd": "RGB-D camera scans (Kinect, RealSense)",
    "rooms": "rooms reconstructed from RGB-D video (ScanNet-style meshes)",
}


@app.command()
@guarded
def models(
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON object per network.")] = False,
) -> None:
    """List the bundled networks, what each is for and the settings it carries (the defaults of
    --min-points and --join-min-points, its normal block, colour scale and growing reach)."""
    rows = []
    for name in BUNDLED_MODELS:
        checkpoint, _ = load_model(name, "cpu")
        config = checkpoint.model.config
        rows.append(
            {
                "name": name,
                "for": PURPOSE.get(name, ""),
                "file": checkpoint.path.name,
                "sha256": checkpoint.digest[:12],
                **{key: getattr(config, key) for key in SHOWN},
            }
        )
    if as_json:
        print(json.dumps(rows, indent=2))
        return
    for row in rows:
        print(f"{row['name']}: {row['for']} ({row['file']}, sha256 {row['sha256']})")
        normals = (
            f"the {row['normals_k']} nearest raw points"
            if row["normals_k"]
            else "{0}x{0}x{0} voxels".format(2 * row["normal_reach"] + 1)
        )
        print(
            f"  normals over {normals}, min_points {row['min_points']}, join_min_points {row['join_min_points']}, "
            f"colour_scale {row['colour_scale']:g}, reach {row['reach']}"
        )
