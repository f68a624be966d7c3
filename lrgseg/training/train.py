"""Training: simulate region growing on labelled scans, then fit LRGNet on the recorded steps.

One JSON config reproduces a run (``lrgseg train --config run.json``); every run writes that
config, a JSON-lines log (one line per epoch: loss, add/remove accuracy, validation figures,
samples/s) and two checkpoints per epoch into its output folder: ``model.pt`` (the engine's
format) and ``state.pt`` (optimizer and epoch, for ``--resume``).

Sources are strings: a path, folder or glob of labelled scans (anything :func:`lrgseg.training.datasets.iter_scans`
reads), or ``synth:KIND:FIRST-LAST`` for the project's generator; each may end in ``@VOXEL`` to set
its voxel size (in the scans' units), e.g. ``synth:tabletop:0-199@0.005``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import shutil
import time
from collections.abc import Iterator
from concurrent.futures import ALL_COMPLETED, FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.errors import LrgsegError, OutputError
from lrgseg.io.atomic import atomic_output
from lrgseg.training.simulate import Augmentation, Samples, SimulationSettings, simulate_cloud

#: Fine-tuning defaults (``init`` given): the rgbd recipe's. With plain training settings (lr 1e-3,
#: simulation at the network's reach 2, no blending) two epochs on 13 real rooms made the default
#: network worse on those same rooms (mIoU .345 -> .211) and on 10 others (.282 -> .164); with these
#: it held mIoU (.280) and raised ARI (.528 -> .612) and precision (.173 -> .233) on the 10 others.
FINE_TUNE = {"learning_rate": 3e-4, "simulation_reach": 1, "init_share": 0.3}


@dataclass
class TrainConfig:
    sources: list[str]
    validation: list[str] = field(default_factory=list)
    out: str = "runs/lrgnet"
    epochs: int = 10
    batch_size: int = 64
    learning_rate: float | None = None  #: None: 1e-3 from random weights, FINE_TUNE["learning_rate"] with ``init``
    anneal_epochs: int = 0  #: the last N epochs lower the learning rate to 0 along a half cosine (0: constant)
    average_epochs: int = 1  #: the network written is the mean of the weights after each of the last N epochs
    device: str = "auto"
    seed: int = 0
    field: str = "instance"
    voxel_size: float = 0.1  #: for sources without ``@VOXEL``
    augment: bool | dict = True  #: True: the default augmentation; False: none; a dict: Augmentation fields to change
    workers: int = 2
    encoder_widths: tuple[int, ...] = (64, 64, 64, 128, 512)
    head_widths: tuple[int, ...] = (256, 128)
    inlier_points: int = 256
    neighbor_points: int = 256
    region_radius: float = 16.0  #: see lrgseg.grow.network.LRGNet.region_frame (0: off)
    reach: int = 2  #: growing neighbourhood in voxels the model runs with (stored in it; see lrgseg.grow.engine)
    #: the neighbourhood the simulation grows with (None: ``reach``, FINE_TUNE["simulation_reach"] with ``init``)
    simulation_reach: int | None = None
    plane_distance: bool = True  #: the plane-distance input (see lrgseg.grow.network.RegionFrame)
    normal_reach: int = 1  #: the normals' voxel block (see lrgseg.core.features.voxel_block_normals)
    normals_k: int = 0  #: > 0: normals over this many nearest raw points instead (stored in the network)
    max_samples_per_scene: int = 4000
    detour_probability: float = (
        0.0  #: patch-shaped simulation mistakes per step (see lrgseg.training.simulate.simulate_scan)
    )
    max_hours: float = 0.0  #: stop after this much training time (0: no limit); the last epoch is kept
    #: start from this network (a bundled name such as "rgbd", or a checkpoint file) instead of random
    #: weights; its shape and input settings replace the config's (see :func:`_init_network`)
    init: str | None = None
    #: settings of the init network to change first, those that keep its weights' shapes
    #: (e.g. {"colour_scale": 0.3, "normal_reach": 2, "min_points": 40}; see lrgseg.grow.network.ModelConfig)
    init_settings: dict = dataclasses.field(default_factory=dict)  # (the name ``field`` is the label setting here)
    #: the network written is this share of init's weights plus the rest of the trained ones (WiSE-FT:
    #: interpolating keeps what the init network did well while adding what fine-tuning learnt)
    init_share: float | None = None  #: None: 0 from random weights, FINE_TUNE["init_share"] with ``init``

    def __post_init__(self) -> None:
        """Resolve the settings left to None, so that a saved config names what ran."""
        tuned = (
            FINE_TUNE
            if self.init is not None
            else {"learning_rate": 1e-3, "simulation_reach": self.reach, "init_share": 0.0}
        )
        for name, value in tuned.items():
            if getattr(self, name) is None:
                setattr(self, name, value)
        from lrgseg.pipeline import check_length

        check_length(self.voxel_size, "voxel_size")
        _check_number("learning_rate", self.learning_rate, positive=True)
        _check_number("max_hours", self.max_hours)
        _check_number("init_share", self.init_share, most=1.0)

    @classmethod
    def read(cls, path: str | Path) -> dict:
        """The settings a JSON config file gives (unresolved: command-line options may still change
        ``init``, on which the defaults depend)."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise LrgsegError(f"{path}: cannot read training config ({exc})") from None
        if unknown := _unknown(data, cls):
            raise LrgsegError(f"{path}: unknown training config keys {unknown}")
        return data

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        return cls(**cls.read(path))

    def save(self, path: str | Path) -> None:
        with atomic_output(path) as stream:
            stream.write((json.dumps(asdict(self), indent=2) + "\n").encode("utf-8"))


def _check_number(name: str, value: object, *, positive: bool = False, most: float | None = None) -> None:
    """Refuse a setting that is not a finite number of at least 0 (above 0 if ``positive``, at most ``most``)."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not number or value < 0 or (positive and value == 0) or (most is not None and value > most):
        bounds = "above 0" if positive else f"from 0 to {most:g}" if most is not None else "0 or more"
        raise LrgsegError(f"{name} {value!r}: must be a finite number {bounds}", param=name)


def _unknown(keys, cls) -> list[str]:
    """The names in ``keys`` that are not fields of the dataclass ``cls``, sorted (for an error message)."""
    return sorted(set(keys) - set(cls.__dataclass_fields__))


def parse_source(source: str, default_voxel: float) -> tuple[str, float]:
    spec, _, voxel = source.rpartition("@") if "@" in source else (source, "", "")
    try:
        size = float(voxel) if voxel else default_voxel
    except ValueError:
        size = None
    if size is None or not 0 < size < float("inf"):
        raise LrgsegError(f"source {source!r}: the part after @ must be a positive voxel size (file units)")
    return spec, size


def _synth_spec(spec: str) -> tuple[str, range]:
    """``synth:KIND:FIRST-LAST`` -> (KIND, seeds)."""
    from lrgseg.synth import SCENE_KINDS, seed_range

    try:
        _, kind, span = spec.split(":")
        seeds = seed_range(span)
    except ValueError:
        raise LrgsegError(f"source {spec!r}: expected synth:KIND:FIRST-LAST, FIRST <= LAST") from None
    if kind not in SCENE_KINDS:
        raise LrgsegError(f"source {spec!r}: unknown scene kind {kind!r}; choose one of {', '.join(SCENE_KINDS)}")
    return kind, seeds


def _scans(spec: str, field: str) -> Iterator[tuple[int, object]]:
    """``(k, scene)`` for every scan of a source, reading the source once: a synthetic scene as
    ``(kind, seed)`` for the worker to generate, a file as a cloud reduced to what simulation reads."""
    if spec.startswith("synth:"):
        kind, seeds = _synth_spec(spec)
        yield from enumerate((kind, s) for s in seeds)
        return
    from lrgseg.training.datasets import iter_scans

    for k, (_, cloud) in enumerate(iter_scans(spec, field=field)):
        yield (
            k,
            PointCloud.from_arrays(
                cloud.xyz, colors=cloud.colors, intensity=cloud.intensity, **{field: cloud.fields[field]}
            ),
        )


def augmentation(config: TrainConfig) -> Augmentation | None:
    """The config's ``augment`` as an :class:`Augmentation` (None: off); unknown fields are refused."""
    if config.augment is False:
        return None
    changes = {} if config.augment is True else dict(config.augment)
    if unknown := _unknown(changes, Augmentation):
        raise LrgsegError(f"augment: unknown augmentation settings {unknown}")
    return Augmentation(**changes)


def _simulate_job(args) -> int:
    scene, voxel, index, field_name, augment, settings, seed, shard = args
    rng = np.random.default_rng([seed, index])
    if isinstance(scene, tuple):
        from lrgseg.synth import generate_scene

        scene = generate_scene(*scene)
    samples = simulate_cloud(scene, voxel, rng, field=field_name, augmentation=augment, settings=settings)
    samples.save(shard)
    return len(samples)


def build_samples(sources: list[str], config: TrainConfig, folder: Path, log=print) -> list[Path]:
    """Simulate every scan of ``sources`` into ``folder`` (one shard per scan; existing shards reused).

    At most two scans per worker are in flight, so a large dataset is never held in memory at once.
    The folder's ``made_of.json`` records what the shards were simulated from, so that shards of other
    sources or settings are refused rather than trained on."""
    folder.mkdir(parents=True, exist_ok=True)
    settings = SimulationSettings(
        inlier_points=config.inlier_points,
        neighbor_points=config.neighbor_points,
        max_samples_per_scene=config.max_samples_per_scene,
        detour_probability=config.detour_probability,
        normal_reach=config.normal_reach,
        normals_k=config.normals_k,
        reach=config.reach if config.simulation_reach is None else config.simulation_reach,
    )
    augment = augmentation(config)
    _check_made_of(folder, sources, config, settings, augment)
    workers = max(1, config.workers)
    shards: list[Path] = []
    done = total = 0
    start = time.time()
    with ProcessPoolExecutor(max_workers=workers) as pool:
        pending: set = set()

        def collect(block: bool) -> None:
            nonlocal pending, done, total
            finished, pending = wait(pending, return_when=FIRST_COMPLETED if block else ALL_COMPLETED)
            for future in finished:
                total += future.result()
                done += 1
                if done % 10 == 0:
                    log(f"simulated {done} scans, {total} samples, {time.time() - start:.0f} s")

        for src_index, source in enumerate(sources):
            spec, voxel = parse_source(source, config.voxel_size)
            for k, scene in _scans(spec, config.field):
                shard = folder / f"s{src_index:02d}_{k:05d}.npz"
                shards.append(shard)
                if shard.exists():
                    continue
                job = (scene, voxel, src_index * 1_000_000 + k, config.field, augment, settings, config.seed, shard)
                pending.add(pool.submit(_simulate_job, job))
                if len(pending) >= 2 * workers:
                    collect(block=True)
        collect(block=False)
    if done:
        log(f"simulated {done} scans, {total} samples, {time.time() - start:.0f} s")
    return shards


def _check_made_of(folder: Path, sources, config: TrainConfig, settings, augment) -> None:
    """Record what ``folder``'s samples are simulated from, refusing shards made from anything else."""
    made_of = {
        "sources": list(sources),
        "voxel_size": config.voxel_size,
        "field": config.field,
        "seed": config.seed,
        "settings": asdict(settings),
        "augment": asdict(augment) if augment is not None else None,
    }
    made_of = json.loads(json.dumps(made_of))
    record = folder / "made_of.json"
    if any(folder.glob("*.npz")) and (not record.is_file() or json.loads(record.read_text()) != made_of):
        raise LrgsegError(
            f"{folder}: holds samples simulated from other sources or settings than this run's; "
            "start a new run (another --out, or --force to replace the run)"
        )
    with atomic_output(record) as stream:
        stream.write(json.dumps(made_of, indent=1).encode())


RUN_FILES = ("config.json", "model.pt", "state.pt", "log.jsonl", "samples")  #: what a run folder holds


def open_run(out: Path, *, resume: bool = False, force: bool = False) -> bool:
    """Make ``out`` ready for a run; True if this call created it.  A folder holding a run is
    continued only with ``resume`` and replaced only with ``force`` (its files removed first, so no
    stale sample or log of the old run survives into the new one)."""
    held = [name for name in RUN_FILES if (out / name).exists()]
    if resume:
        if not (out / "state.pt").is_file():
            raise OutputError(f"{out}: no state.pt to resume from; start the run without --resume")
        return False
    if held and not force:
        raise OutputError(
            f"{out}: already holds a run ({', '.join(held)}); use --resume to continue it or --force to start over"
        )
    if held:
        _remove_run(out)
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out}: cannot make the run folder ({exc.strerror})") from None
    if not os.access(out, os.W_OK):
        raise OutputError(f"{out}: the run folder is not writable")
    return created


def _remove_run(out: Path) -> None:
    """Remove the files of a run (:data:`RUN_FILES`) from ``out``, and nothing else of it."""
    for name in RUN_FILES:
        path = out / name
        shutil.rmtree(path) if path.is_dir() else path.unlink(missing_ok=True)


def load_samples(shards: list[Path]) -> Samples:
    parts = [Samples.load(s) for s in shards if s.exists()]
    parts = [p for p in parts if len(p)]
    if not parts:
        raise LrgsegError("the sources produced no training samples")
    return Samples.concatenate(parts)


def _prior(targets: np.ndarray) -> float:
    """Share of positive targets (the heads' class prior, see LRGNet.prior_logit), kept off 0 and 1."""
    return float(np.clip(targets.mean(dtype=np.float64), 1e-3, 1 - 1e-3))


def _batches(n: int, batch: int, rng: np.random.Generator) -> Iterator[np.ndarray]:
    order = rng.permutation(n)
    for start in range(0, n - batch + 1, batch):
        yield order[start : start + batch]


def _evaluate(model, samples: Samples, device, batch: int = 256) -> dict:
    """Loss and balanced accuracies of the add/remove heads on recorded samples."""
    import torch

    from lrgseg.grow.network import step_loss

    model.eval()
    loss_sum, n = 0.0, 0
    hits = np.zeros((2, 2))  # [head, class] correct counts
    tot = np.zeros((2, 2))
    with torch.inference_mode():
        for start in range(0, len(samples), batch):
            sl = slice(start, start + batch)
            inl = torch.from_numpy(samples.inliers[sl].astype(np.float32)).to(device)
            nb = torch.from_numpy(samples.neighbors[sl].astype(np.float32)).to(device)
            rt = torch.from_numpy(samples.remove[sl]).to(device)
            at = torch.from_numpy(samples.add[sl]).to(device)
            rl, al = model(inl, nb)
            loss_sum += float(step_loss(rl, al, rt, at)) * len(inl)
            n += len(inl)
            for h, (logit, target) in enumerate(((al, at), (rl, rt))):
                pred = (logit > 0).cpu().numpy()
                t = target.cpu().numpy().astype(bool)
                for c in (0, 1):
                    hits[h, c] += (pred[t == c] == c).sum()
                    tot[h, c] += (t == c).sum()
    model.train()
    acc = np.where(tot > 0, hits / np.maximum(tot, 1), np.nan).mean(axis=1)
    return {"loss": loss_sum / max(n, 1), "add_acc": float(acc[0]), "remove_acc": float(acc[1])}


def _learning_rate(config: TrainConfig, epoch: int, progress: float) -> float:
    """Constant, then a half cosine to 0 over the last ``anneal_epochs`` epochs.  Why: at a constant
    rate the last epoch's quality is a lucky draw (docs/design.md)."""
    first = config.epochs - config.anneal_epochs
    if config.anneal_epochs <= 0 or epoch < first:
        return config.learning_rate
    t = (epoch - first + progress) / config.anneal_epochs
    return config.learning_rate * 0.5 * (1.0 + np.cos(np.pi * t))


def _running_average(average: dict | None, model, index: int) -> dict | None:
    """The mean of the weights after each averaged epoch, ``index`` the count of averaged epochs before
    this one (negative: not averaging yet).  Why: the mean of the last epochs' weights beats each
    epoch alone (docs/design.md)."""
    if index < 0:
        return None
    current = {k: v.detach().clone() for k, v in model.state_dict().items()}
    if index == 0:
        return current
    if average is None:
        raise LrgsegError("average_epochs: the state to resume from has no running average")
    return {k: (average[k] * index + v) / (index + 1) if v.is_floating_point() else v for k, v in current.items()}


#: the TrainConfig fields that describe the network rather than the run: an ``init`` network brings its own
NETWORK_FIELDS = (
    "encoder_widths",
    "head_widths",
    "inlier_points",
    "neighbor_points",
    "region_radius",
    "reach",
    "plane_distance",
    "normal_reach",
    "normals_k",
)


def _fresh_network(config: TrainConfig, samples: Samples):
    """A randomly initialised network shaped by the config, with the samples' class priors."""
    from lrgseg.grow.network import LRGNet, ModelConfig

    return LRGNet(
        ModelConfig.from_dict(
            {
                **{name: getattr(config, name) for name in NETWORK_FIELDS},
                "add_prior": _prior(samples.add),
                "remove_prior": _prior(samples.remove),
            }
        )
    )


def _init_network(config: TrainConfig):
    """A copy of ``config.init`` to fine-tune (None without one), its settings copied into the config.

    The network keeps everything it was trained with (shape, input settings, colour scale, class
    priors), so it stays a drop-in for the one it starts from; the config's network fields take its
    values, so the simulation prepares matching features and the saved config tells the truth."""
    if config.init is None:
        if config.init_settings or config.init_share:
            raise LrgsegError("init_settings and init_share need an init network")
        return None
    if not 0 <= config.init_share < 1:
        raise LrgsegError(f"init_share {config.init_share}: must be at least 0 and below 1")
    from lrgseg.grow.models import model_file
    from lrgseg.grow.network import ModelConfig, load_checkpoint

    if unknown := _unknown(config.init_settings, ModelConfig):
        raise LrgsegError(f"init_settings: unknown network settings {unknown}")
    start = load_checkpoint(model_file(config.init, param="init"), "cpu", overrides=config.init_settings).model
    for name in NETWORK_FIELDS:
        setattr(config, name, getattr(start.config, name))
    return start


def _blend(model, init_state: dict | None, share: float):
    """``model`` with ``share`` of ``init_state`` mixed into its weights (a copy; the model itself without a state)."""
    if init_state is None:
        return model
    blended = copy.deepcopy(model)
    blended.load_state_dict(
        {
            k: share * init_state[k] + (1 - share) * v if v.is_floating_point() else v
            for k, v in model.state_dict().items()
        }
    )
    return blended


def train(config: TrainConfig, *, resume: bool = False, force: bool = False, log=print) -> Path:
    """Run the whole recipe; returns the path of the final ``model.pt``.  A run that fails before its
    first epoch is saved leaves no run behind (see :func:`open_run` for an existing run folder)."""
    from lrgseg.grow.models import resolve_device

    if not 1 <= config.average_epochs <= config.epochs:
        raise LrgsegError(f"average_epochs {config.average_epochs}: must be 1 to epochs ({config.epochs})")
    for source in [*config.sources, *(config.validation or [])]:
        spec, _ = parse_source(source, config.voxel_size)
        if spec.startswith("synth:"):
            _synth_spec(spec)
    start = _init_network(config)
    device = resolve_device(config.device)
    out = Path(config.out)
    created = open_run(out, resume=resume, force=force)
    if resume:
        _check_resumable(config, out)
    try:
        return _fit(config, start, device, out, resume, log)
    except BaseException:
        if not resume and not (out / "model.pt").exists():  # no epoch saved: no run to leave behind
            if created:
                shutil.rmtree(out, ignore_errors=True)
            else:
                _remove_run(out)
        raise


def _check_resumable(config: TrainConfig, out: Path) -> None:
    """Refuse, before anything in the run folder changes, a resumed run whose network would differ
    from the one its saved state holds (the weights would not fit it)."""
    saved = out / "config.json"
    if not saved.is_file():
        return
    stored, wanted = TrainConfig.read(saved), json.loads(json.dumps(asdict(config)))  # tuples as lists
    changed = [name for name in (*NETWORK_FIELDS, "init") if name in stored and stored[name] != wanted[name]]
    if changed:
        raise LrgsegError(
            f"{out}: its network was made with other {', '.join(changed)} ({saved}); resume with that config, "
            "or start a new run (--out elsewhere, or --force)"
        )


def _fit(config: TrainConfig, start, device, out: Path, resume: bool, log) -> Path:
    """:func:`train` in a run folder made ready: simulate, then fit epoch by epoch."""
    import torch

    from lrgseg.grow.network import save_checkpoint, step_loss

    config.save(out / "config.json")
    torch.manual_seed(config.seed)
    train_samples = load_samples(build_samples(config.sources, config, out / "samples" / "train", log))
    val_samples = (
        load_samples(build_samples(config.validation, config, out / "samples" / "val", log))
        if config.validation
        else None
    )
    log(f"{len(train_samples)} training samples" + (f", {len(val_samples)} validation" if val_samples else ""))

    model = (start if start is not None else _fresh_network(config, train_samples)).to(device)
    init_state = None  #: the start's weights, kept only when they are blended into what is written
    if start is not None:
        if config.init_share:
            init_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        log(f"fine-tuning {config.init}")
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    first_epoch = 0
    average = None  #: running mean of the weights over the averaged epochs so far
    state_path = out / "state.pt"
    if resume:
        state = torch.load(state_path, map_location=device, weights_only=False)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        first_epoch = state["epoch"] + 1
        average = state.get("average")
        log(f"resumed after epoch {state['epoch'] + 1}")
    started = time.time()
    log_path = out / "log.jsonl"
    for epoch in range(first_epoch, config.epochs):
        t0 = time.time()
        model.train()
        losses = []
        rng = np.random.default_rng([config.seed, epoch])  # per epoch, so a resumed run is the same run
        n_batches = max(len(train_samples) // config.batch_size, 1)
        for step, idx in enumerate(_batches(len(train_samples), config.batch_size, rng)):
            for group in optimizer.param_groups:
                group["lr"] = _learning_rate(config, epoch, step / n_batches)
            idx = np.sort(idx)
            inl = torch.from_numpy(train_samples.inliers[idx].astype(np.float32)).to(device)
            nb = torch.from_numpy(train_samples.neighbors[idx].astype(np.float32)).to(device)
            rt = torch.from_numpy(train_samples.remove[idx]).to(device)
            at = torch.from_numpy(train_samples.add[idx]).to(device)
            rl, al = model(inl, nb)
            loss = step_loss(rl, al, rt, at)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(float(loss.detach()))
        seconds = time.time() - t0
        record = {
            "epoch": epoch + 1,
            "train_loss": float(np.mean(losses)) if losses else float("nan"),
            "samples_per_s": len(losses) * config.batch_size / max(seconds, 1e-9),
            "epoch_s": seconds,
        }
        if config.average_epochs > 1:
            average = _running_average(average, model, epoch - (config.epochs - config.average_epochs))
        shipped = model
        if average is not None:
            shipped = copy.deepcopy(model)
            shipped.load_state_dict(average)
        shipped = _blend(shipped, init_state, config.init_share)
        if val_samples is not None:
            record.update({f"val_{k}": v for k, v in _evaluate(shipped, val_samples, device).items()})
        meta = {"epoch": epoch + 1, "train_config": asdict(config), "log": record}
        save_checkpoint(shipped, out / "model.pt", meta)
        with atomic_output(state_path) as stream:
            torch.save(
                {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "epoch": epoch, "average": average},
                stream,
            )
        with open(log_path, "a") as fh:
            fh.write(json.dumps(record) + "\n")
        log(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in record.items()))
        if config.max_hours and time.time() - started > config.max_hours * 3600:
            log(f"stopping after {epoch + 1} epochs: max_hours={config.max_hours} reached")
            break
    return out / "model.pt"
