"""``lrgseg train`` (fit the network on labelled scans) and ``lrgseg synth`` (write generated scenes)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from lrgseg import io as lio
from lrgseg.cli.common import QuietOption, app, check_point_outputs, guarded
from lrgseg.errors import LrgsegError, OutputError


@app.command()
@guarded
def train(
    sources: list[str] = typer.Argument(
        None,
        help="Labelled scans: files, folders, globs, dataset roots or "
        "synth:KIND:FIRST-LAST; each may end in @VOXEL (a voxel size in file units).",
    ),
    config: Path | None = typer.Option(
        None, "--config", help="JSON config (see lrgseg.training.train.TrainConfig); command-line options override it."
    ),
    out: Path | None = typer.Option(None, "--out", help="Run folder (config, log, checkpoints)."),
    validation: list[str] | None = typer.Option(None, "--val", help="Validation sources (repeatable)."),
    epochs: int | None = typer.Option(None, min=1, help="Passes over the samples (default 10)."),
    batch_size: int | None = typer.Option(None, "--batch", min=1, help="Samples per step (default 64)."),
    learning_rate: float | None = typer.Option(
        None,
        "--lr",
        help="Default 1e-3, or 3e-4 with --init (which also "
        "simulates with reach 1 and blends 0.3 of the start back in).",
    ),
    anneal_epochs: int | None = typer.Option(
        None, min=0, help="Lower --lr to 0 along a half cosine over the last N epochs."
    ),
    device: str | None = typer.Option(None, help="auto | cpu | cuda"),
    voxel_size: float | None = typer.Option(None, help="Voxel size for sources without @VOXEL."),
    field: str | None = typer.Option(None, help="Instance field of the labelled scans."),
    workers: int | None = typer.Option(None, min=1, help="Processes for the simulation."),
    resume: bool = typer.Option(
        False, help="Continue the run in --out from its last epoch (with its own config.json unless --config)."
    ),
    force: bool = typer.Option(False, "--force", "-f", help="Replace the run --out already holds."),
    quiet: QuietOption = False,
    init: str | None = typer.Option(
        None,
        "--init",
        help="Fine-tune this network (a bundled one, see 'lrgseg models', or a .pt) instead of starting from "
        "random weights.",
    ),
) -> None:
    """Train the network on labelled scans (region-growing simulation, then fitting)."""
    from lrgseg.training.train import TrainConfig
    from lrgseg.training.train import train as run_training

    run_config = out / "config.json" if out is not None and resume and config is None else None
    if run_config is not None and run_config.is_file():  # resuming a run: its own config is the default
        config = run_config
    base = TrainConfig.read(config) if config else {"sources": []}
    overrides = {
        "sources": sources or None,
        "out": str(out) if out else None,
        "validation": validation or None,
        "epochs": epochs,
        "batch_size": batch_size,
        "learning_rate": learning_rate,
        "anneal_epochs": anneal_epochs,
        "device": device,
        "voxel_size": voxel_size,
        "field": field,
        "workers": workers,
        "init": init,
    }
    base.update({k: v for k, v in overrides.items() if v is not None})
    if not base.get("sources"):
        raise LrgsegError("no training sources: give SOURCES or --config")
    cfg = TrainConfig(**base)
    say = (lambda line: None) if quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    path = run_training(cfg, resume=resume, force=force, log=say)
    print(path)


@app.command()
@guarded
def synth(
    kind: str = typer.Argument(..., help="tabletop | clutter | room | scannet | outdoor"),
    out_dir: Path = typer.Argument(..., help="Folder for the scenes."),
    seeds: str = typer.Option("0", help="Seed or range FIRST-LAST."),
    fmt: str = typer.Option("ply", "--format", help="ply | las | laz | npz | txt"),
    force: bool = typer.Option(False, "--force", "-f", help="Replace existing files."),
    quiet: QuietOption = False,
) -> None:
    """Write labelled synthetic scenes (fields instance and semantic) from the project's generator.
    Outdoor scenes written as LAS/LAZ are classified as a LiDAR provider would (ASPRS classes: ground
    2, low vegetation 3, trees 5, buildings 6, the rest 1)."""
    from lrgseg.synth import SCENE_KINDS, generate_scene, seed_range
    from lrgseg.synth.semantics import asprs_classification

    if kind not in SCENE_KINDS:
        raise LrgsegError(f"unknown scene kind {kind!r}; choose from {', '.join(SCENE_KINDS)}")
    try:
        span = seed_range(seeds)
    except ValueError:
        raise LrgsegError(f"--seeds {seeds!r}: expected N or FIRST-LAST, FIRST <= LAST") from None
    targets = [out_dir / f"{kind}_{s:04d}.{fmt}" for s in span]
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(f"{out_dir}: is a file, not a folder for the scenes")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file where a folder on the way should be, a read-only file system
        raise OutputError(f"{out_dir}: cannot make the output folder ({exc.strerror})") from None
    check_point_outputs([], targets, force)
    for s, target in zip(span, targets):
        scene = generate_scene(kind, s)
        if kind == "outdoor" and lio.format_of(target) == "las":
            scene.fields["classification"] = asprs_classification(scene.fields["semantic"])
        lio.write(scene, target, replace=force)
        if not quiet:
            print(target)
