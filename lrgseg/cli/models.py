"""``lrgseg models``: the bundled networks and the settings each carries (the defaults it brings)."""

from __future__ import annotations

import json
from typing import Annotated

import typer

from lrgseg.cli.common import app, guarded
from lrgseg.grow.models import BUNDLED_MODELS, load_model

#: the carried settings a user meets as options or behaviour, in the order shown
SHOWN = ("normal_reach", "min_points", "join_min_points", "colour_scale", "reach")
PURPOSE = {"default": "rooms, outdoor LiDAR, synthetic scenes", "rgbd": "RGB-D camera scans (Kinect, RealSense)"}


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
        print(
            "  normals over {0}x{0}x{0} voxels, min_points {1}, join_min_points {2}, colour_scale {3:g}, "
            "reach {4}".format(
                2 * row["normal_reach"] + 1,
                row["min_points"],
                row["join_min_points"],
                row["colour_scale"],
                row["reach"],
            )
        )
