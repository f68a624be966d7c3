"""How a labelled file was made: lrgseg's version and the settings that decide the labels.

Written with every ``segment`` output (an ``lrgseg`` VLR in LAS/LAZ, a ``comment lrgseg {...}`` line
in PLY, ``NAME.EXT.json`` beside formats with no place for it) and shown by ``lrgseg info``, so that a
result can be traced and remade (same version, network, search, seed and voxel size: same labels).
"""

from __future__ import annotations

import json
from pathlib import Path

from lrgseg.io.atomic import atomic_output

PLY_COMMENT = "lrgseg "
SIDECAR_SUFFIX = ".json"


def record(options, *, voxel_size: float | None, unit: str | None, field: str, ground: str | None = None) -> dict:
    """The provenance of one labelling with :class:`lrgseg.pipeline.SegmentOptions` ``options``;
    ``ground``: how the ground became one instance ("class 2", "estimated"; None: it did not)."""
    from lrgseg import __version__

    lrgnet = options.method == "lrgnet"
    network = None
    if lrgnet:
        network = (
            "default"
            if options.model is None
            else (options.model if Path(options.model).suffix == "" else Path(options.model).name)
        )
    return {
        "software": "lrgseg",
        "version": __version__,
        "method": options.method,
        "network": network,
        "search": options.search if lrgnet else None,
        "seed": options.seed,
        "voxel_size": voxel_size,
        "unit": unit,
        "field": field,
        "ignore_classes": list(options.ignored_classes),
        "ground_instance": options.ground_instance,
        "ground": ground,
    }


#: formats that carry the provenance inside the file; the others get a sidecar
IN_FILE_FORMATS = ("ply", "las")


def sidecar_path(path: Path) -> Path:
    return path.with_name(path.name + SIDECAR_SUFFIX)


def sidecar_for(path: Path) -> Path | None:
    """The sidecar a labelled ``path`` gets (None where its format carries the provenance itself)."""
    from lrgseg.io import format_of

    return None if format_of(path) in IN_FILE_FORMATS else sidecar_path(path)


def write_sidecar(path: Path, provenance: dict, *, replace: bool = True) -> None:
    with atomic_output(sidecar_path(path), replace=replace) as stream:
        stream.write((json.dumps(provenance, indent=2) + "\n").encode())


def ply_comment(provenance: dict) -> str:
    return PLY_COMMENT + json.dumps(provenance, separators=(",", ":"))


def from_ply_comments(comments: list[str]) -> dict | None:
    for comment in reversed(comments):
        if comment.startswith(PLY_COMMENT + "{"):
            return _loads(comment[len(PLY_COMMENT) :])
    return None


def read_sidecar(path: Path) -> dict | None:
    side = sidecar_path(path)
    return _loads(side.read_text()) if side.is_file() else None


def _loads(text: str) -> dict | None:
    try:
        value = json.loads(text)
    except ValueError:
        return None
    return value if isinstance(value, dict) else None
