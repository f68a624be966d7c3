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
    ``ground``: how the ground became one instance ("class 2", "estimated"; None: it did not).

    Every setting that decides the labels is in it (None: the network's own, which its name or
    checksum fixes), so that the same version remakes them."""
    from lrgseg import __version__

    lrgnet = options.method == "lrgnet"
    network = checksum = None
    if lrgnet:
        from lrgseg.grow.models import BUNDLED_MODELS, model_file
        from lrgseg.pipeline import AUTO

        network = "default" if options.model is None else options.model
        if network not in (*BUNDLED_MODELS, AUTO):  # the user's checkpoint or run folder: its name says not which
            checksum = _sha256(model_file(network))
            network = Path(network).name
    search = options.search if lrgnet else None
    return {
        "software": "lrgseg",
        "version": __version__,
        "method": options.method,
        "network": network,
        "network_sha256": checksum,
        "search": search,
        "restarts": options.restarts if search and search.startswith("restart") else None,
        "beam_width": options.beam_width if search and search.startswith("beam") else None,
        "seed": options.seed,
        "voxel_size": voxel_size,
        "unit": unit,
        "normals_k": options.normals_k,
        "min_points": options.min_points,
        "join_min_points": options.join_min_points if lrgnet else None,
        "merge_planes": options.merge_planes if lrgnet else None,
        "align_walls": options.align_walls,
        "tile_size": options.tile_size,
        "tile_buffer": options.tile_buffer,
        "field": field,
        "ignore_classes": list(options.ignored_classes),
        "ground_instance": options.ground_instance,
        "ground": ground,
    }


def _sha256(path: Path) -> str:
    import hashlib

    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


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
