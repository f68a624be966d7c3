"""The segmentation pipeline as one object: :class:`SegmentOptions` holds every setting, validated once;
:class:`Segmenter` loads the network once and runs cloud -> voxels -> features -> growing -> labels.

Every front end (``lrgseg.segment``, the CLI, ``bench``, tiling, Open3D, PDAL, the benchmarks)
builds a :class:`Segmenter`, so a new setting is one new field here and reaches all of them, and an
unknown one is refused by name everywhere.  The shape follows scikit-learn's ``DBSCAN`` /
``dbscan()``: the class holds the parameters, :func:`segment` is the one-line functional form.

>>> import numpy as np, lrgseg
>>> xyz = np.random.default_rng(0).random((2000, 3))
>>> labels = lrgseg.Segmenter(method="dbscan", voxel_size=0.05).segment(xyz)
>>> labels.shape, labels.dtype.name
((2000,), 'int32')
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from lrgseg.baselines import METHODS, run_baseline
from lrgseg.classes import (
    GROUND,
    nothing_to_grow,
    parse_classes,
    put_back,
    selection,
    unclassified,
    warn_no_ground,
)
from lrgseg.cloud import PointCloud
from lrgseg.core.features import Scan, prepare_scan, suggest_voxel_size
from lrgseg.core.voxel import isolated_share
from lrgseg.errors import InputError, LrgsegError
from lrgseg.grow import STRATEGIES
from lrgseg.grow.models import check_device, check_model, load_model
from lrgseg.grow.postprocess import MIN_SEGMENT, fill_unlabelled, join_split_regions, renumber_by_first_point
from lrgseg.io.common import cloud_name
from lrgseg.profiles import ROOM_MAX_M, ScanProfile, cloud_profile, reach_m, scan_profile
from lrgseg.units import warn_degrees

AUTO = "auto"  #: the ``model`` that picks a network per scan (:mod:`lrgseg.profiles`)
#: every value ``method`` takes: the network, the ground-truth oracle, and the classical baselines
ALL_METHODS = ("lrgnet", "oracle", *METHODS)
#: the methods the command line offers (the oracle, an upper bound for research, is left to the API)
LISTED_METHODS = tuple(m for m in ALL_METHODS if m != "oracle")
DEFAULT_BUFFER_FRACTION = 0.2  #: default ``tile_buffer`` as a fraction of ``tile_size`` (docs/scale.md, session 9)
#: every voxel size a Segmenter resolves is logged here (see :meth:`Segmenter.voxel_size_for`)
VOXEL_LOG = logging.getLogger("lrgseg.voxel")
#: how the ground became one instance (:func:`log_ground`)
GROUND_LOG = logging.getLogger("lrgseg.ground")


@dataclass(frozen=True)
class SegmentOptions:
    """Every setting of one segmentation, checked when it is made (``LrgsegError`` naming the parameter).

    Each field's ``help`` metadata is its command-line help: ``lrgseg segment`` and ``lrgseg bench``
    make one flag per field, so a new setting is this one field (and its check).

    Parameters
    ----------
    method : ``lrgnet`` (the network), ``oracle`` (decisions from a ground-truth field) or a
        classical baseline (:data:`lrgseg.baselines.METHODS`).
    model : ``auto`` (the network and settings :mod:`lrgseg.profiles` picks for each scan; see
        :meth:`Segmenter.for_cloud`), a bundled network's name (``lrgseg models``) or a checkpoint file.
    search : the region search strategy, one of :data:`lrgseg.grow.STRATEGIES`.
    device : ``auto`` | ``cpu`` | ``cuda`` | ``cuda:N``.
    seed : makes the sampling of the network's inputs, and so every strategy, reproducible.
    voxel_size : the cloud is thinned to one point per voxel of this size (file units); None picks
        1.5 times the median point spacing, rounded to a 1-2-5 step, and larger where the points are
        too sparse to fill that grid (:func:`lrgseg.core.features.suggest_voxel_size`), and at least
        the profile's room voxel (0.1 m) for room scans under ``model="auto"``.
    min_points : segments of at most this many voxel points are dissolved into their neighbours
        (None: the network's own; 0 keeps every segment).
    join_min_points : touching segments of at least this many voxel points that the network would
        grow into each other are joined after growing (None: the network's own; 0 never).
    normals_k : > 0: normals over the k nearest raw points before thinning instead of the voxel block
        (None: the profile's under ``model="auto"``, else the network's own).
    merge_planes : after growing, join nearby coplanar segments of one colour and give each large
        plane back the points the segments beside it took (:func:`lrgseg.grow.merge.merge_coplanar`,
        :func:`~lrgseg.grow.merge.reclaim_plane_points`; lrgnet only; None: the profile's under
        ``model="auto"``, else off).
    align_walls : before thinning, turn the scan about the vertical so that its dominant walls run
        along the voxel grid (:func:`lrgseg.core.features.wall_yaw`; every point keeps its label;
        one pass only, not tiles; None: the profile's under ``model="auto"``, on for laser-scanned
        rooms, else off).
    restarts, beam_width : the sizes of the ``restart-*`` and ``beam-*`` searches.
    tile_size, tile_buffer : segment in square XY tiles of ``tile_size`` with a ``tile_buffer``
        overlap (file units; default 20 % of the tile) to bound memory (None: no tiling).
    ignore_classes : ASPRS classes that take no part in growing and are labelled -1: "2,7,18" or a
        sequence of ints, kept as the canonical "2,7,18" ("none": every class takes part; None: noise,
        7 and 18); see :mod:`lrgseg.classes` and :attr:`ignored_classes`.
    ground_instance : leave the ground (class 2) out of growing and label it as one instance of its own
        (None: wherever the cloud has classified ground and ``ignore_classes`` keeps it, and on clouds
        over 25 m across without a classification the ground :func:`lrgseg.ground.estimate_ground`
        finds; True: that estimate on any cloud without a classification too; False: the ground is
        grown like any other class).
    """

    method: str = field(
        default="lrgnet",
        metadata={"help": (f"Segmentation method: {', '.join(LISTED_METHODS)}.")},
    )
    model: str = field(
        default=AUTO,
        metadata={
            "help": (
                "Network: auto (picked per scan from its extent and density, with the settings that "
                "suit it; printed on stderr), a bundled one by name (see 'lrgseg models') or a .pt written by "
                "'lrgseg train'."
            )
        },
    )
    search: str = field(default="greedy", metadata={"help": f"Region search strategy: {', '.join(STRATEGIES)}."})
    device: str = field(default="auto", metadata={"help": "Where the network runs: auto, cpu, cuda or cuda:N."})
    seed: int = field(default=0, metadata={"help": ("Random seed (same input, seed and device give the same labels).")})
    voxel_size: float | None = field(
        default=None, metadata={"help": ("Voxel size in file units (default: chosen from the cloud's point spacing).")}
    )
    min_points: int | None = field(
        default=None,
        metadata={
            "help": (
                "Segments of at most this many voxel points are merged into their neighbours "
                "(default: the network's own, see 'lrgseg models'; 0 keeps every segment)."
            )
        },
    )
    join_min_points: int | None = field(
        default=None,
        metadata={
            "help": (
                "After growing, join touching segments of at least this many voxel points that the network would "
                "grow into each other (default: the network's own, see 'lrgseg models'; 0 never)."
            )
        },
    )
    normals_k: int | None = field(
        default=None,
        metadata={
            "help": (
                "Estimate normals over this many nearest raw points (before thinning, as PCL does) instead of the "
                "network's voxel block (0). Default: 15 on evenly sampled room scans with --model auto, else the "
                "network's own."
            )
        },
    )
    merge_planes: bool | None = field(
        default=None,
        metadata={
            "help": (
                "After growing, join nearby segments that are one plane in one colour (pieces of a wall split by "
                "lighting or by an object in front of it), and give a wall or floor back the points the objects "
                "beside it took. Default: on for room scans with --model auto, else off."
            )
        },
    )
    align_walls: bool | None = field(
        default=None,
        metadata={
            "help": (
                "Turn the scan about the vertical so that its walls run along the voxel grid before thinning (a "
                "scan comes at any angle; the network reads walls across the grid worse). Default: on for room "
                "scans of uneven density (laser scans) with --model auto, else off."
            )
        },
    )
    restarts: int = field(default=10, metadata={"help": "Stochastic runs per seed of the restart-* searches."})
    beam_width: int = field(
        default=3, metadata={"help": "Regions kept, and candidates per region, of the beam-* searches."}
    )
    tile_size: float | None = field(
        default=None,
        metadata={
            "help": (
                "Segment in square XY tiles of this edge (file units, about 150 voxels or more) so that memory stays "
                "bounded on huge clouds; instances crossing tile borders are stitched. Default: one pass, and tiles "
                "chosen from memory and density for a LAS/LAZ file too big for one; 0 forces one pass."
            )
        },
    )
    tile_buffer: float | None = field(
        default=None,
        metadata={
            "help": (
                "Overlap around each tile (file units, below half the tile; default 20 % of the tile size); "
                "make it larger than the objects to be kept whole."
            )
        },
    )
    ignore_classes: str | None = field(
        default=None,
        metadata={
            "help": (
                "ASPRS classes (comma-separated, e.g. 2,7,18: ground and noise) that take no part in growing and are "
                "labelled -1; 'none' lets every class take part. Default: 7,18 (noise). "
                "Withheld points never take part."
            )
        },
    )
    ground_instance: bool | None = field(
        default=None,
        metadata={
            "help": (
                "Leave the ground (class 2) out of growing and label it as one instance of its own (the last id). "
                "Default: on wherever the file has classified ground, and estimated (a morphological ground filter) "
                "on scans over 25 metres across without a classification; --no-ground-instance grows it like any class."
            )
        },
    )

    def __post_init__(self) -> None:
        if self.method not in ALL_METHODS:
            raise LrgsegError(
                f"method {self.method!r}: unknown; choose from {', '.join(LISTED_METHODS)}", param="method"
            )
        if self.search not in STRATEGIES:
            raise LrgsegError(f"search {self.search!r}: unknown; choose from {', '.join(STRATEGIES)}", param="search")
        if self.model is None or isinstance(self.model, Path):
            object.__setattr__(self, "model", AUTO if self.model is None else str(self.model))
        if self.model != AUTO and self.method == "lrgnet":
            check_model(self.model)
        check_device(str(self.device))
        _check_int(self.seed, "seed")
        check_length(self.voxel_size, "voxel_size")
        for name in ("min_points", "join_min_points", "normals_k"):
            if getattr(self, name) is not None:
                _check_int(getattr(self, name), name)
        for name in ("restarts", "beam_width"):
            _check_int(getattr(self, name), name, least=1)
        for name, value in (
            ("merge_planes", self.merge_planes),
            ("align_walls", self.align_walls),
            ("ground_instance", self.ground_instance),
        ):
            if not isinstance(value, (bool, np.bool_, type(None))):
                raise LrgsegError(f"{name} {getattr(self, name)!r}: expected true or false", param=name)
        check_length(self.tile_size, "tile_size", zero_is_none=True)
        if self.tile_size:
            buffer = DEFAULT_BUFFER_FRACTION * self.tile_size if self.tile_buffer is None else self.tile_buffer
            if not (isinstance(buffer, (int, float)) and math.isfinite(buffer) and 0 <= buffer < self.tile_size / 2):
                raise LrgsegError(
                    f"tile_buffer {_as_typed(buffer)}: must be at least 0 and below half of tile_size "
                    f"({self.tile_size / 2:g})",
                    param="tile_buffer",
                )
            object.__setattr__(self, "tile_buffer", float(buffer))
        elif self.tile_buffer is not None:
            one_pass = " above 0 (tile_size 0 is one pass, without tiles to buffer)" if self.tile_size == 0 else ""
            raise LrgsegError(f"tile_buffer needs tile_size{one_pass}", param="tile_buffer")
        if self.ground_instance and GROUND in parse_classes(self.ignore_classes):
            raise LrgsegError(
                "ground_instance and ignore_classes with 2 (the ground) contradict each other: give one of them",
                param="ground_instance",
            )
        if self.ignore_classes is not None:
            canonical = ",".join(map(str, parse_classes(self.ignore_classes)))
            object.__setattr__(self, "ignore_classes", canonical or "none")

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any], *, parse_strings: bool = False) -> SegmentOptions:
        """Options from a mapping (keyword arguments, PDAL's ``pdalargs``); unknown names are refused by name.

        ``parse_strings`` reads string values as the field's type (``"0.25"`` -> 0.25), as they
        arrive from pipeline files and command lines."""
        unknown = sorted(set(options) - set(OPTION_NAMES))
        if unknown:
            raise LrgsegError(
                f"unknown option(s) {', '.join(map(repr, unknown))}; known: {', '.join(OPTION_NAMES)}", param=unknown[0]
            )
        if parse_strings:
            options = {name: _parse(name, value) for name, value in options.items()}
        return cls(**options)

    def replace(self, **changes: Any) -> SegmentOptions:
        """A copy with ``changes`` applied (validated again)."""
        return SegmentOptions.from_mapping({**dataclasses.asdict(self), **changes})

    @property
    def automatic(self) -> bool:
        """The network and its settings are picked per scan (``model="auto"`` with the network)."""
        return self.method == "lrgnet" and self.model == AUTO

    @property
    def tiled(self) -> bool:
        return bool(self.tile_size)

    @property
    def ignored_classes(self) -> tuple[int, ...]:
        """The classes left out of growing: the option, else noise (7, 18)."""
        return parse_classes(self.ignore_classes)


#: the names :class:`SegmentOptions` accepts, in order
OPTION_NAMES = tuple(f.name for f in dataclasses.fields(SegmentOptions))


def _parse(name: str, value: Any) -> Any:
    """``value`` read as the type of option ``name`` when it is a string ("none" / "" read as None)."""
    if not isinstance(value, str):
        return value
    annotation = str(next(f.type for f in dataclasses.fields(SegmentOptions) if f.name == name))
    if name == "ignore_classes":
        return value  # parsed by SegmentOptions: "none" there means no class, not the default
    if "None" in annotation and value.strip().lower() in ("", "none", "null", "auto"):
        return None
    if annotation.startswith("bool"):
        if value.strip().lower() not in ("true", "false", "1", "0", "yes", "no"):
            raise LrgsegError(f"{name} {value!r}: expected true or false", param=name)
        return value.strip().lower() in ("true", "1", "yes")
    kind = float if "float" in annotation else int if "int" in annotation else str
    try:
        return kind(value)
    except ValueError:
        raise LrgsegError(f"{name} {value!r}: expected a {kind.__name__}", param=name) from None


def _check_int(value: object, name: str, *, least: int = 0) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise LrgsegError(f"{name} {value!r}: must be a whole number, {least} or more", param=name)


def check_length(value: object, name: str, *, zero_is_none: bool = False) -> None:
    """Refuse a length (file units) that is given but not a positive finite number."""
    if value is None or (zero_is_none and value == 0):
        return
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.floating, np.integer))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise LrgsegError(f"{name} {_as_typed(value)}: must be a positive number of file units", param=name)


def _as_typed(value: object) -> str:
    """A number as a user would have typed it: ``-5`` for the -5.0 a flag parsed ``-5`` into."""
    if isinstance(value, (float, np.floating)) and math.isfinite(value) and float(value).is_integer():
        return str(int(value))
    return repr(value)


class Prepared(NamedTuple):
    """A cloud made ready for growing: the scan of its finite points, which points those are, and the voxel size."""

    scan: Scan
    finite: np.ndarray
    voxel_size: float


def log_ground(name: str, points: int, estimated: bool) -> None:
    """Tell :data:`GROUND_LOG` that ``points`` ground points (of class 2, or ``estimated``) are one
    instance (record attributes ``points``, ``kind`` and ``how``, a phrase)."""
    kind = "estimated" if estimated else "class 2"
    how = "estimated (the scan has no classification)" if estimated else "of class 2"
    extra = {"points": points, "kind": kind, "how": how}
    GROUND_LOG.info("%s: %d ground points %s are one instance", name, points, how, extra=extra)


def as_cloud(data: PointCloud | np.ndarray, colors: np.ndarray | None = None) -> PointCloud:
    """A :class:`PointCloud` from what a script has at hand: a cloud, an Open3D point cloud (legacy or
    tensor, read as :func:`lrgseg.integrations.open3d.from_open3d` reads it), or (N, 3) coordinates
    and optional colours."""
    if type(data).__module__.startswith("open3d"):
        from lrgseg.integrations.open3d import from_open3d

        data = from_open3d(data)
    if isinstance(data, PointCloud):
        if colors is not None:
            raise LrgsegError("colors are given twice: the cloud carries its own", param="colors")
        return data
    xyz = np.asarray(data)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or not np.issubdtype(xyz.dtype, np.number):
        raise LrgsegError(
            f"expected a PointCloud or an (N, 3) array of coordinates, got shape {xyz.shape}", param="cloud"
        )
    if colors is not None and np.shape(colors) != xyz.shape:
        raise LrgsegError(
            f"colors must have the coordinates' shape {xyz.shape}, got {np.shape(colors)}", param="colors"
        )
    return PointCloud.from_arrays(xyz, colors=colors)


class Segmenter:
    """Segments clouds with one set of options; the network is loaded once and reused for every cloud.

    ``Segmenter(options)`` or ``Segmenter(**options)`` (see :class:`SegmentOptions`); both at once apply
    the keywords on top.  A Segmenter pickles as its options only, so process pools and Dask tasks
    carry it cheaply and load the network once per worker.
    """

    def __init__(self, options: SegmentOptions | None = None, /, **overrides: Any):
        if options is None:
            options = SegmentOptions.from_mapping(overrides)
        elif overrides:
            options = options.replace(**overrides)
        self.options = options
        #: the profile that picked this segmenter's settings (see :meth:`for_cloud`), else None
        self.profile: ScanProfile | None = None

    def __repr__(self) -> str:
        changed = {
            f.name: getattr(self.options, f.name)
            for f in dataclasses.fields(SegmentOptions)
            if getattr(self.options, f.name) != f.default
        }
        return f"Segmenter({', '.join(f'{k}={v!r}' for k, v in changed.items())})"

    def replace(self, **changes: Any) -> Segmenter:
        """A segmenter with ``changes`` to its options and the same :attr:`profile`."""
        changed = type(self)(self.options.replace(**changes))
        changed.profile = self.profile
        return changed

    def __getstate__(self) -> dict:
        return {"options": self.options, "profile": self.profile}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["options"])
        self.profile = state.get("profile")

    # --- model="auto": the settings for one scan ------------------------------------------------

    def for_cloud(self, cloud: PointCloud) -> Segmenter:
        """The segmenter that runs on ``cloud``: this one, or with ``model="auto"`` one with the network and
        settings :func:`lrgseg.profiles.cloud_profile` picks for it (its :attr:`profile` says why)."""
        if not self.options.automatic:
            return self
        from lrgseg.io import linear_unit

        xyz = cloud.local_xyz()[cloud.finite_mask()]
        if not len(xyz):
            return self.picked(scan_profile(np.zeros(3), np.zeros(3), unit=None))
        return self.picked(cloud_profile(xyz, unit=linear_unit(cloud)))

    def picked(self, profile: ScanProfile) -> Segmenter:
        """This segmenter with ``profile``'s settings where its options leave them automatic (the
        networks are loaded once per process whichever segmenter asks, :func:`~lrgseg.grow.models.load_model`)."""
        if not self.options.automatic:
            return self
        settings = {"model": "default", **dict(profile.settings)}
        unset = {name: value for name, value in settings.items() if getattr(self.options, name) in (None, AUTO)}
        chosen = type(self)(self.options.replace(**unset))
        chosen.profile = profile
        return chosen

    # --- the network and the settings it carries --------------------------------------------------

    @functools.cached_property
    def _loaded(self):
        """(checkpoint, torch.device) for ``lrgnet``; None for the other methods."""
        if self.options.method != "lrgnet":
            return None
        if self.options.automatic:
            raise LrgsegError(
                "model 'auto' picks a network per scan: use Segmenter.segment, or Segmenter.for_cloud(cloud) first",
                param="model",
            )
        return load_model(self.options.model, self.options.device)

    @property
    def network(self):
        """The loaded checkpoint (:class:`lrgseg.grow.network.Checkpoint`), or None for other methods."""
        return None if self._loaded is None else self._loaded[0]

    def _network_setting(self, name: str, otherwise: int) -> int:
        return otherwise if self.network is None else int(getattr(self.network.model.config, name))

    @property
    def normal_reach(self) -> int:
        """The voxel block normals are estimated over: the network's own, else 3x3x3 (1)."""
        return self._network_setting("normal_reach", 1)

    @property
    def normals_k(self) -> int:
        """kNN normals (> 0) or the voxel block's (0): the option, else the network's own, else 0."""
        if self.options.normals_k is not None:
            return int(self.options.normals_k)
        return self._network_setting("normals_k", 0)

    @property
    def min_points(self) -> int:
        """The fill-in size: the option, else the network's own, else :data:`MIN_SEGMENT`."""
        if self.options.min_points is not None:
            return int(self.options.min_points)
        return self._network_setting("min_points", MIN_SEGMENT)

    @property
    def join_min_points(self) -> int:
        """The size from which touching segments may be joined: the option, else the network's own, else 0."""
        if self.options.join_min_points is not None:
            return int(self.options.join_min_points)
        return self._network_setting("join_min_points", 0)

    # --- the pipeline's steps ---------------------------------------------------------------------

    def voxel_size_for(self, name: str, sample_xyz: Callable[[], np.ndarray]) -> float:
        """The voxel size: the option, or one suggested from ``sample_xyz()`` (called only then).

        Logged on :data:`VOXEL_LOG` (record attributes ``voxel_size``, ``chosen`` and ``how``, a phrase
        saying where it came from), so that a front end can show and record it."""
        chosen = self.options.voxel_size is None
        if chosen:
            try:
                voxel_size = suggest_voxel_size(sample_xyz())
            except ValueError:
                raise InputError(f"{name}: all points are identical; there is nothing to segment") from None
            how = "chosen from the point spacing"
            if self.profile is not None and self.profile.min_voxel is not None and voxel_size < self.profile.min_voxel:
                how = f"the {self.profile.kind} profile's (the point spacing suggests {voxel_size:g})"
                voxel_size = self.profile.min_voxel
        else:
            voxel_size, how = float(self.options.voxel_size), "as given"
        VOXEL_LOG.info(
            "%s: voxel size %g", name, voxel_size, extra={"voxel_size": voxel_size, "chosen": chosen, "how": how}
        )
        return voxel_size

    def prepare(
        self, cloud: PointCloud, *, voxel_size: float | None = None, origin: np.ndarray | None = None
    ) -> Prepared:
        """Validate ``cloud`` and prepare its finite points for growing.

        ``voxel_size`` overrides the option (tiles share the whole cloud's); ``origin`` fixes the voxel
        grid (tiles share the whole cloud's grid)."""
        name, finite = finite_points(cloud)
        if voxel_size is None:
            voxel_size = self.voxel_size_for(name, lambda: cloud.local_xyz()[finite])
        try:
            scan = prepare_scan(
                cloud,
                voxel_size,
                points_mask=finite,
                normal_reach=self.normal_reach,
                origin=origin,
                normals_k=self.normals_k,
                # tiles (an origin given) keep the whole cloud's grid: only a cloud in one pass is turned
                align_walls=bool(self.options.align_walls) and origin is None,
            )
        except ValueError as exc:  # voxel keys out of range: a voxel far too small for the extent
            raise InputError(f"{name}: {exc}") from None
        return Prepared(scan, finite, float(voxel_size))

    def policy(self, scan: Scan, truth: np.ndarray | None = None):
        """The add/remove decision maker for a prepared scan: the network, or the ground-truth oracle."""
        from lrgseg.grow.search import NetworkPolicy, OraclePolicy

        if self.options.method == "oracle":
            if truth is None:
                raise LrgsegError("method 'oracle' needs a ground-truth field (truth_field)", param="method")
            return OraclePolicy(truth)
        checkpoint, device = self._loaded
        expected = checkpoint.model.config.normal_reach
        if scan.normal_reach != expected:
            raise LrgsegError(
                f"the scan's normals span {2 * scan.normal_reach + 1}^3 voxels but this network "
                f"expects {2 * expected + 1}^3; prepare it with Segmenter.prepare"
            )
        if device.type == "cpu":
            import torch

            torch.set_num_threads(1)  # per-step tensors are small: one thread is fastest
        return NetworkPolicy(checkpoint.model, device, scan.features)

    def segment_scan(
        self,
        scan: Scan,
        *,
        truth: np.ndarray | None = None,
        progress: Callable[[int], None] | None = None,
        seedable: np.ndarray | None = None,
    ) -> np.ndarray:
        """(M,) labels of a prepared scan's kept points: growing (or a baseline), join, fill-in.
        ``seedable``: the points regions may start from (a tile's, lrgseg.scale), default all."""
        if self.options.method in METHODS:
            return run_baseline(self.options.method, scan, min_size=self.min_points)
        from threadpoolctl import threadpool_limits

        from lrgseg.grow.engine import GrowContext
        from lrgseg.grow.search import segment_scan

        policy = self.policy(scan, truth)
        ctx = GrowContext(scan, reach=policy.reach, seedable=seedable)
        with threadpool_limits(1, user_api="blas"):  # a step's products are small: one thread is fastest
            labels, _ = segment_scan(
                ctx,
                policy,
                strategy=self.options.search,
                seed=self.options.seed,
                restarts=self.options.restarts,
                beam_width=self.options.beam_width,
                progress=progress,
            )
            if self.join_min_points:
                labels = join_split_regions(
                    ctx, policy, labels, self.join_min_points, rng=np.random.default_rng(self.options.seed)
                )
        labels = fill_unlabelled(scan, labels, min_size=self.min_points)
        if self.options.merge_planes:
            from lrgseg.grow.merge import merge_coplanar, reclaim_plane_points

            labels = reclaim_plane_points(scan, merge_coplanar(scan, labels))
        return labels

    def segment(
        self,
        cloud: PointCloud | np.ndarray,
        colors: np.ndarray | None = None,
        *,
        truth_field: str | None = None,
        progress: bool = False,
        **tiling: Any,
    ) -> np.ndarray:
        """Instance labels for every point: (N,) int32, -1 for points with non-finite coordinates
        (or that no segment took), instances 0..K-1 numbered by first point.

        ``cloud`` is a :class:`PointCloud` or (N, 3) coordinates with optional (N, 3) ``colors``;
        ``truth_field`` names the ground truth the ``oracle`` method reads. Points of an ignored class
        (and withheld ones) take no part (:mod:`lrgseg.classes`).  ``tiling``: how tiles run
        (``workers``, ``scheduler``, ``scratch`` of :func:`lrgseg.tiling.segment_tiled`)."""
        cloud = as_cloud(cloud, colors)
        if self.options.automatic:
            return self.for_cloud(cloud).segment(cloud, truth_field=truth_field, progress=progress, **tiling)
        from lrgseg.io import linear_unit

        warn_degrees(cloud_name(cloud), linear_unit(cloud))
        keep, ground = selection(
            cloud,
            self.options.ignored_classes,
            self.options.ground_instance,
            # a file without classes can honour "none", and has its ground estimated, not a class named
            required=self.options.ignore_classes is not None and bool(self.options.ignored_classes),
        )
        estimated = None
        if ground is None:
            ground = estimated = self._estimated_ground(cloud, keep)
            if ground is not None:
                keep = ~ground if keep is None else keep & ~ground
        if ground is None and self.options.ground_instance:
            warn_no_ground(cloud_name(cloud))
        elif ground is not None:
            log_ground(cloud_name(cloud), int(ground.sum()), estimated is not None)
        if keep is None:
            return self._segment_points(cloud, truth_field, progress, **tiling)
        if not keep.any() and ground is None:
            raise nothing_to_grow(cloud_name(cloud))
        from lrgseg.io import subset

        # the ground may leave too little to grow (one stray point): that is unlabelled, not an error
        growable = keep.any() and (ground is None or (keep & cloud.finite_mask()).sum() >= 2)
        grown = self._segment_points(subset(cloud, keep), truth_field, progress, **tiling) if growable else -1
        return put_back(np.asarray(grown, np.int32), keep, ground, len(cloud))

    def estimates_ground(self, lo: np.ndarray, hi: np.ndarray, unit: str | None) -> bool:
        """Whether the ground of a scan over ``lo``-``hi`` (file units) that no class marks is estimated
        to be one instance: asked for (``ground_instance=True``), or by default on scans wider than a
        room (outdoor). One rule for a cloud in memory and a merge streamed in tiles."""
        wanted = self.options.ground_instance
        if wanted is False or GROUND in self.options.ignored_classes:
            return False
        return bool(wanted) or reach_m(lo, hi, unit) > ROOM_MAX_M

    def _estimated_ground(self, cloud: PointCloud, keep: np.ndarray | None) -> np.ndarray | None:
        """The ground of a cloud whose classification says nothing of it, where :meth:`estimates_ground`
        says so: :func:`lrgseg.ground.estimate_ground` of the finite points that take part (None: not
        estimated, or none is ground)."""
        import laspy

        from lrgseg.ground import estimate_ground, fits_raster, warn_too_sparse
        from lrgseg.io import linear_unit

        finite = cloud.finite_mask()
        if not finite.any() or not unclassified(cloud):
            return None
        xyz = cloud.local_xyz()
        extent = xyz[finite].min(axis=0), xyz[finite].max(axis=0)
        unit = linear_unit(cloud)
        candidate = finite if keep is None else finite & keep
        if not self.estimates_ground(*extent, unit) or candidate.sum() < 2:
            return None
        header = getattr(cloud.source, "header", None)
        if isinstance(header, laspy.LasHeader):  # a LAS file's raster lies where its streamed tiles put it
            bounds = np.asarray(header.mins) - cloud.origin, np.asarray(header.maxs) - cloud.origin
        else:
            bounds = extent
        if not fits_raster(*bounds, unit, int(candidate.sum())):
            warn_too_sparse(cloud_name(cloud))
            return None
        ground = np.zeros(len(cloud), bool)
        ground[candidate] = estimate_ground(xyz[candidate], unit, bounds=bounds)
        return ground if ground.any() else None

    def _segment_points(self, cloud: PointCloud, truth_field: str | None, progress: bool, **tiling: Any) -> np.ndarray:
        """:meth:`segment` on every point of ``cloud`` (the class selection made)."""
        if self.options.tiled:
            from lrgseg.tiling import segment_tiled

            return segment_tiled(self, cloud, truth_field=truth_field, progress=progress, **tiling)
        scan, finite, voxel_size = self.prepare(cloud)
        if len(scan) < 2:
            chosen = " (chosen from the point spacing)" if self.options.voxel_size is None else ""
            raise InputError(
                f"{cloud_name(cloud)}: all points fall into one voxel of {voxel_size:g}{chosen}; "
                "give a smaller voxel size",
                param="voxel_size",
            )
        if self.options.voxel_size is not None and (isolated := isolated_share(scan.grid.keys)) > 0.5:
            warnings.warn(
                f"{cloud_name(cloud)}: {isolated:.0%} of the voxel points have no "
                f"neighbour within one {voxel_size:g} voxel, so nearly every point would be its own "
                "instance; the voxel size is far smaller than the point spacing (leave it out to have one "
                "chosen)",
                stacklevel=2,
            )
        truth = None if truth_field is None else cloud.require_field(truth_field)[finite][scan.grid.kept]
        with progress_bar(len(scan), "growing", enabled=progress) as report:
            voxel_labels = self.segment_scan(scan, truth=truth, progress=report)
        labels = np.full(len(cloud), -1, dtype=np.int32)
        labels[finite] = scan.grid.expand(voxel_labels)
        return renumber_by_first_point(labels)


def segment(
    cloud: PointCloud | np.ndarray,
    colors: np.ndarray | None = None,
    *,
    truth_field: str | None = None,
    progress: bool = False,
    **options: Any,
) -> np.ndarray:
    """Instance labels for every point of ``cloud``: ``Segmenter(**options).segment(cloud, colors)``.

    ``options`` are those of :class:`SegmentOptions`.  Returns (N,) int32: -1 for no instance,
    instances 0..K-1 (the convention of Open3D's ``cluster_dbscan``).  Reuse one :class:`Segmenter`
    for many clouds to load the network once.
    """
    return Segmenter(**options).segment(cloud, colors, truth_field=truth_field, progress=progress)


def finite_points(cloud: PointCloud) -> tuple[str, np.ndarray]:
    """The cloud's display name and its finite-coordinate mask; refuses clouds with no usable point
    and warns about the points that will be labelled -1."""
    name = cloud_name(cloud)
    if len(cloud) == 0:
        raise InputError(f"{name}: the cloud has no points")
    finite = cloud.finite_mask()
    dropped = int((~finite).sum())
    if dropped == len(cloud):
        raise InputError(f"{name}: no point has finite coordinates")
    if dropped:
        warnings.warn(f"{name}: {dropped} point(s) with NaN/Inf coordinates are ignored and labelled -1", stacklevel=3)
    return name, finite


class progress_bar:
    """A rich progress bar on stderr as a context manager yielding ``report(done)`` (None when disabled,
    or when stderr is not a terminal: a log file would get an empty line of it)."""

    def __init__(self, total: int, label: str, *, enabled: bool = True):
        self.total, self.label, self.enabled, self._bar = total, label, enabled, None

    def __enter__(self) -> Callable[[int], None] | None:
        if not self.enabled:
            return None
        from rich.console import Console
        from rich.progress import Progress

        console = Console(stderr=True)
        if not console.is_terminal:
            return None
        self._bar = Progress(transient=True, console=console)
        task = self._bar.add_task(self.label, total=self.total)
        self._bar.start()
        return lambda done: self._bar.update(task, completed=done)

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()


__all__ = [
    "ALL_METHODS",
    "AUTO",
    "GROUND_LOG",
    "OPTION_NAMES",
    "VOXEL_LOG",
    "Prepared",
    "SegmentOptions",
    "Segmenter",
    "as_cloud",
    "check_length",
    "segment",
]
