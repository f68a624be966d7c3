"""The Python API behind the command line: segment a :class:`~lrgseg.cloud.PointCloud`.

``segment`` validates the cloud, thins it to one point per voxel, computes features, grows regions
with the bundled (or given) network or runs a classical method, fills in small segments, and
returns one int32 label per input point (-1: no instance; instances 0..K-1), the convention of
Open3D's ``cluster_dbscan``.
"""

from __future__ import annotations

import functools
import warnings
from importlib import resources
from pathlib import Path

import numpy as np

from .cloud import PointCloud
from .errors import InputError, LrgsegError
from .features import Scan, prepare_scan, suggest_voxel_size

#: Names ``--model`` accepts besides a file: the networks shipped in the package (see MODEL_CARD.md).
#: ``default`` serves rooms, outdoor scans and synthetic data. ``rgbd`` is for RGB-D camera scans
#: (Kinect, RealSense): ``default`` fine-tuned on plain and cluttered synthetic table-tops, with colour
#: differences scaled by 0.3 (their colour varies more within an object than the training scenes'
#: does), normals over 5x5x5 voxels (their depth noise is about a 5 mm voxel), segments of up to
#: 40 voxel points filled in and touching segments of at least 2000 joined where it would grow them
#: into each other. Each file carries these settings.
BUNDLED_MODELS = {"default": "lrgnet-default.pt", "rgbd": "lrgnet-rgbd.pt"}


def bundled_model_path(name: str = "default") -> Path:
    """The file of the bundled network ``name`` inside the package."""
    return Path(str(resources.files("lrgseg") / "models" / BUNDLED_MODELS[name]))


def default_model_path() -> Path:
    """The network ``segment`` runs when none is named."""
    return bundled_model_path("default")


def resolve_device(device: str):
    """``auto`` -> CUDA when present, else CPU; a clear error when CUDA is asked for and absent."""
    import torch

    if device not in ("auto", "cpu", "cuda") and not device.startswith("cuda:"):
        raise LrgsegError(f"unknown device {device!r}; use auto, cpu or cuda")
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise LrgsegError("--device cuda was requested but no CUDA device is available to PyTorch "
                          f"(torch {torch.__version__}); use --device cpu or auto")
    return torch.device(device)


@functools.lru_cache(maxsize=4)
def _load(path: str, device: str):
    from .model import load_checkpoint

    return load_checkpoint(path, device)


def model_file(model: str | Path | None = None) -> Path:
    """The checkpoint file ``model`` names: a name of :data:`BUNDLED_MODELS` (``None``: ``default``) or a path."""
    name = "default" if model is None else str(model)
    if name not in BUNDLED_MODELS:
        return Path(model).resolve()
    path = bundled_model_path(name)
    if not path.is_file():
        raise LrgsegError(f"the bundled model {path.name} is missing from this installation; pass --model")
    return path.resolve()


def load_model(model: str | Path | None = None, device: str = "auto"):
    """The checkpoint ``model`` (see :func:`model_file`) on the resolved device, cached."""
    dev = resolve_device(device)
    return _load(str(model_file(model)), str(dev)), dev


def finite_points(cloud: PointCloud) -> tuple[str, np.ndarray]:
    """The cloud's display name and its finite-coordinate mask; refuses clouds with no usable point
    and warns about the points that will be labelled -1."""
    name = cloud.path.name if cloud.path is not None else "input"
    if len(cloud) == 0:
        raise InputError(f"{name}: the cloud has no points")
    finite = cloud.finite_mask()
    dropped = int((~finite).sum())
    if dropped == len(cloud):
        raise InputError(f"{name}: no point has finite coordinates")
    if dropped:
        warnings.warn(f"{name}: {dropped} point(s) with NaN/Inf coordinates are ignored and labelled -1",
                      stacklevel=3)
    return name, finite


def resolve_voxel_size(name: str, voxel_size: float | None, sample_xyz) -> float:
    """``voxel_size``, or one suggested from ``sample_xyz()`` (called only then); refuses bad values."""
    if voxel_size is None:
        try:
            voxel_size = suggest_voxel_size(sample_xyz())
        except ValueError:
            raise InputError(f"{name}: all points are identical; there is nothing to segment") from None
    if not np.isfinite(voxel_size) or voxel_size <= 0:
        raise InputError(f"{name}: the voxel size must be a positive number, got {voxel_size}")
    return float(voxel_size)


def truth_values(cloud: PointCloud, field: str | None) -> np.ndarray | None:
    """The ground-truth field ``field`` of every point (None when no field is asked for)."""
    if field is None:
        return None
    if field not in cloud.fields:
        raise InputError(f"no field {field!r} in the cloud")
    return np.asarray(cloud.fields[field])


def _network_setting(name: str, otherwise: int, method: str, model: str | Path | None, device: str) -> int:
    """The setting ``name`` the network carries (:class:`lrgseg.model.ModelConfig`) for ``lrgnet``,
    ``otherwise`` for the other methods."""
    if method != "lrgnet":
        return otherwise
    return getattr(load_model(model, device)[0].model.config, name)


def normal_reach(method: str = "lrgnet", model: str | Path | None = None, device: str = "auto") -> int:
    """The voxel block the normals must be estimated over for ``method``: the network's own setting
    for ``lrgnet``, the reference's 3x3x3 (1) otherwise."""
    return _network_setting("normal_reach", 1, method, model, device)


def default_min_points(method: str = "lrgnet", model: str | Path | None = None, device: str = "auto") -> int:
    """The default fill-in size for ``method``: the one the network was chosen with for ``lrgnet``,
    :data:`lrgseg.baselines.MIN_SEGMENT` otherwise."""
    from .baselines import MIN_SEGMENT

    return _network_setting("min_points", MIN_SEGMENT, method, model, device)


def default_join_min_points(method: str = "lrgnet", model: str | Path | None = None, device: str = "auto") -> int:
    """The default size from which touching segments may be joined after growing: the network's own
    for ``lrgnet`` (0 for ``default``), 0 (never) otherwise."""
    return _network_setting("join_min_points", 0, method, model, device)


def prepare(cloud: PointCloud, voxel_size: float | None = None, *,
            normal_reach: int = 1) -> tuple[Scan, np.ndarray, float]:
    """Validate ``cloud`` and prepare its finite points.  Returns the scan, the finite mask, the voxel size."""
    name, finite = finite_points(cloud)
    voxel_size = resolve_voxel_size(name, voxel_size, lambda: cloud.local_xyz()[finite])
    try:
        scan = prepare_scan(cloud, voxel_size, points_mask=finite, normal_reach=normal_reach)
    except ValueError as exc:  # voxel keys out of range: a voxel far too small for the extent
        raise InputError(f"{name}: {exc}") from None
    if len(scan) < 2:
        raise InputError(f"{name}: all points fall into one {voxel_size:g} voxel; use a smaller --voxel-size")
    return scan, finite, float(voxel_size)


def make_policy(scan: Scan, *, method: str = "lrgnet", device: str = "auto", model: str | Path | None = None,
                truth: np.ndarray | None = None):
    """The add/remove decision maker for ``method`` ("lrgnet" or "oracle") on a prepared scan."""
    from .search import NetworkPolicy, OraclePolicy

    if method == "oracle":
        if truth is None:
            raise LrgsegError("method 'oracle' needs a ground-truth field")
        return OraclePolicy(truth)
    if method != "lrgnet":
        from .baselines import METHODS

        raise LrgsegError(f"unknown method {method!r}; choose from lrgnet, oracle, {', '.join(METHODS)}")
    import torch

    checkpoint, dev = load_model(model, device)
    expected = checkpoint.model.config.normal_reach
    if scan.normal_reach != expected:
        raise LrgsegError(f"the scan's normals span {2 * scan.normal_reach + 1}^3 voxels but this network expects "
                          f"{2 * expected + 1}^3; prepare it with normal_reach={expected} (see lrgseg.api.normal_reach)")
    if dev.type == "cpu":
        torch.set_num_threads(1)  # per-step tensors are small: one thread is fastest (measured)
    return NetworkPolicy(checkpoint.model, dev, scan.features)


def segment_scan_labels(scan: Scan, *, method: str = "lrgnet", search: str = "greedy", device: str = "auto",
                        seed: int = 0, model: str | Path | None = None, truth: np.ndarray | None = None,
                        progress=None, min_points: int | None = None,
                        join_min_points: int | None = None) -> np.ndarray:
    """Labels per kept voxel point of a scan prepared with :func:`normal_reach` (-1 only where nothing
    could be assigned)."""
    from .baselines import METHODS, fill_unlabelled, run_baseline

    min_points = default_min_points(method, model, device) if min_points is None else int(min_points)
    join_min_points = (default_join_min_points(method, model, device) if join_min_points is None
                       else int(join_min_points))
    for name, value in (("min_points", min_points), ("join_min_points", join_min_points)):
        if value < 0:
            raise LrgsegError(f"{name} {value}: must be 0 or more")
    if method in METHODS:
        return run_baseline(method, scan, min_size=min_points)
    from .engine import GrowContext
    from .search import STRATEGIES, join_split_regions, segment_scan

    if search not in STRATEGIES:
        raise LrgsegError(f"unknown search strategy {search!r}; choose from {', '.join(STRATEGIES)}")
    policy = make_policy(scan, method=method, device=device, model=model, truth=truth)
    ctx = GrowContext(scan, reach=policy.reach)
    labels, _ = segment_scan(ctx, policy, strategy=search, seed=seed, progress=progress)
    if join_min_points:
        labels = join_split_regions(ctx, policy, labels, join_min_points, rng=np.random.default_rng(seed))
    return fill_unlabelled(scan, labels, min_size=min_points)


def segment(cloud: PointCloud, *, voxel_size: float | None = None, search: str = "greedy", device: str = "auto",
            seed: int = 0, model: str | Path | None = None, method: str = "lrgnet", progress: bool = False,
            truth_field: str | None = None, tile_size: float | None = None,
            tile_buffer: float | None = None, min_points: int | None = None,
            join_min_points: int | None = None) -> np.ndarray:
    """Instance labels for every point of ``cloud``.

    Parameters
    ----------
    voxel_size : size of the voxels the cloud is thinned to (cloud units); ``None`` picks 1.5 times the
        median point spacing, rounded to a 1-2-5 step.
    search : ``greedy`` | ``restart-np`` | ``restart-ml`` | ``beam-np`` | ``beam-ml``.
    device : ``auto`` | ``cpu`` | ``cuda``.
    seed : makes the stochastic strategies reproducible (greedy ignores it).
    model : a checkpoint written by ``lrgseg train``, or a name of :data:`BUNDLED_MODELS`
        (``None``: ``default``; ``rgbd`` for RGB-D camera scans).
    method : ``lrgnet``, ``oracle`` (decisions from ``truth_field``) or a classical baseline
        (see :data:`lrgseg.baselines.METHODS`).
    progress : show a progress bar on stderr.
    min_points : segments of at most this many voxel points are dissolved into their neighbours
        (default: the network's own, see :func:`default_min_points`); 0 keeps every segment.
    join_min_points : after growing, touching segments of at least this many voxel points that the
        network would grow into each other are joined (default: the network's own, see
        :func:`default_join_min_points`; 0 never joins; see :func:`lrgseg.search.join_split_regions`).
    tile_size, tile_buffer : segment in square XY tiles of ``tile_size`` with a ``tile_buffer`` overlap
        (file units; default 10 % of the tile) to bound memory, see :mod:`lrgseg.tiling`; None or 0: no tiling.

    Returns
    -------
    (N,) int32: -1 for points with non-finite coordinates, instances 0..K-1 otherwise.
    """
    if tile_size or tile_buffer is not None:
        from .tiling import segment_tiled

        return segment_tiled(cloud, tile_size, tile_buffer=tile_buffer, voxel_size=voxel_size, search=search,
                             device=device, seed=seed, model=model, method=method, progress=progress,
                             truth_field=truth_field, min_points=min_points, join_min_points=join_min_points)
    scan, finite, _ = prepare(cloud, voxel_size, normal_reach=normal_reach(method, model, device))
    truth = truth_values(cloud, truth_field)
    if truth is not None:
        truth = truth[finite][scan.grid.kept]
    report = None
    bar = None
    if progress:
        from rich.progress import Progress

        bar = Progress(transient=True, console=_stderr_console())
        task = bar.add_task("growing", total=len(scan))
        bar.start()

        def report(done: int) -> None:
            bar.update(task, completed=done)

    try:
        voxel_labels = segment_scan_labels(scan, method=method, search=search, device=device, seed=seed,
                                           model=model, truth=truth, progress=report, min_points=min_points,
                                           join_min_points=join_min_points)
    finally:
        if bar is not None:
            bar.stop()
    labels = np.full(len(cloud), -1, dtype=np.int32)
    labels[finite] = scan.grid.expand(voxel_labels)
    return compact_labels(labels)


def compact_labels(labels: np.ndarray) -> np.ndarray:
    """Renumber instances 0..K-1 in order of first appearance, keeping -1."""
    labels = np.asarray(labels)
    out = np.full(labels.shape, -1, dtype=np.int32)
    valid = labels >= 0
    if valid.any():
        uniq, first, inverse = np.unique(labels[valid], return_index=True, return_inverse=True)
        rank = np.empty(len(uniq), np.int64)
        rank[np.argsort(first)] = np.arange(len(uniq))
        out[valid] = rank[inverse]
    return out


def _stderr_console():
    from rich.console import Console

    return Console(stderr=True)


def evaluate(gt: np.ndarray, pred: np.ndarray, *, xyz: np.ndarray | None = None,
             voxel_size: float | None = None) -> dict[str, float]:
    """The paper's scores (NMI, AMI, ARI, PRC, RCL, mIoU) and class-agnostic AP/AP50/AP25.

    With ``xyz`` and ``voxel_size`` the protocol's figures are computed on one point per voxel and
    the all-point figures are added with an ``all_`` prefix; otherwise on the labels as given.
    """
    from . import metrics

    if xyz is not None and voxel_size is not None:
        return metrics.evaluate_scan(xyz, gt, pred, voxel_size)
    return metrics.scores(gt, pred)
