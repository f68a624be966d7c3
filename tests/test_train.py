"""The training simulation (exact targets, mistake schedule) and a tiny end-to-end training run."""

import dataclasses
import json

import numpy as np
import pytest
from conftest import run
from test_engine import boxes_on_floor

from lrgseg.core.features import prepare_scan
from lrgseg.errors import LrgsegError
from lrgseg.grow.network import load_checkpoint
from lrgseg.training.simulate import (
    Augmentation,
    SimulationSettings,
    illumination_field,
    simulate_cloud,
    simulate_scan,
)
from lrgseg.training.train import TrainConfig, _learning_rate, parse_source, train

SMALL = SimulationSettings(inlier_points=32, neighbor_points=32, max_samples_per_scene=400)


def tiny_config(sources, out, **overrides) -> TrainConfig:
    """A training run of seconds on CPU: a 16-16-32 network on 32-point samples."""
    settings = dict(
        sources=sources,
        out=str(out),
        batch_size=16,
        workers=1,
        encoder_widths=(16, 16, 32),
        head_widths=(16,),
        inlier_points=32,
        neighbor_points=32,
        max_samples_per_scene=100,
        device="cpu",
    )
    return TrainConfig(**{**settings, **overrides})


@pytest.fixture(scope="module")
def scene():
    cloud = boxes_on_floor()
    scan = prepare_scan(cloud, 0.05)
    return scan, np.asarray(cloud.fields["instance"])[scan.grid.kept]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_targets_are_exact_ground_truth(scene, seed):
    scan, truth = scene
    trace: list = []
    samples = simulate_scan(scan, truth, np.random.default_rng(seed), SMALL, trace=trace)
    assert len(samples) and len(trace) >= len(samples)
    assert_targets_exact(scan, truth, samples, trace)


def assert_targets_exact(scan, truth, samples, trace):
    """Every stored sample is one traced step, with targets from the ground truth of its seed's instance."""
    feats = scan.features
    for k in range(len(samples)):
        match = [
            t
            for t in trace
            if np.array_equal(samples.neighbors[k], (feats[t["neighbors"]] - t["median"]).astype(np.float16))
        ]
        assert match, "a stored sample does not correspond to a simulated step"
        t = match[0]
        assert truth[t["seed"]] == t["target"]
        assert np.array_equal(samples.add[k].astype(bool), truth[t["neighbors"]] == t["target"])
        assert np.array_equal(samples.remove[k].astype(bool), truth[t["inliers"]] != t["target"])


def test_mistake_schedule_decays_per_step(scene):
    scan, truth = scene
    trace: list = []
    settings = SimulationSettings(inlier_points=32, neighbor_points=32, mistake_decay=0.05)
    simulate_scan(scan, truth, np.random.default_rng(5), settings, trace=trace)
    by_region: dict[int, list] = {}
    for t in trace:
        by_region.setdefault(t["seed"], []).append(t)
    assert any(len(v) > 3 for v in by_region.values())
    for steps in by_region.values():
        assert steps[0]["p_add"] in settings.mistake_choices and steps[0]["p_remove"] in settings.mistake_choices
        for a, b in zip(steps, steps[1:]):
            assert b["p_add"] == pytest.approx(max(a["p_add"] - 0.05, 0.0))
            assert b["p_remove"] == pytest.approx(max(a["p_remove"] - 0.05, 0.0))


def test_detours_are_coherent_mistakes_with_exact_targets(scene):
    """A detour adds a patch of another instance and keeps it; the stored targets stay exact."""
    scan, truth = scene
    settings = SimulationSettings(
        inlier_points=32, neighbor_points=32, max_samples_per_scene=400, mistake_choices=(0.0,), detour_probability=0.5
    )
    trace: list = []
    samples = simulate_scan(scan, truth, np.random.default_rng(3), settings, trace=trace)
    detoured = [t for t in trace if t["detour"] >= 0]
    assert detoured and all(t["detour"] != t["target"] for t in detoured)
    # Without random flips, wrong inliers can only come from detours: patches of the followed instance.
    wrong = [t for t in trace if (truth[t["inliers"]] != t["target"]).any()]
    assert wrong
    for t in wrong:
        intruders = set(truth[t["inliers"]][truth[t["inliers"]] != t["target"]].tolist())
        followed = {d["detour"] for d in detoured if d["seed"] == t["seed"]}
        assert intruders <= followed
    assert samples.remove.any()
    assert_targets_exact(scan, truth, samples, trace)


def test_simulation_is_reproducible(scene):
    scan, truth = scene
    a = simulate_scan(scan, truth, np.random.default_rng(9), SMALL)
    b = simulate_scan(scan, truth, np.random.default_rng(9), SMALL)
    assert np.array_equal(a.neighbors, b.neighbors) and np.array_equal(a.add, b.add)


def test_simulation_sees_the_normals_the_network_will_get():
    cloud = boxes_on_floor(0)
    wide = simulate_cloud(cloud, 0.1, np.random.default_rng(3), settings=dataclasses.replace(SMALL, normal_reach=2))
    same = simulate_cloud(cloud, 0.1, np.random.default_rng(3), settings=SMALL)
    assert np.array_equal(wide.add, same.add)  # the same growth; only the normal columns differ
    assert np.array_equal(wide.neighbors[..., :6], same.neighbors[..., :6])
    assert not np.allclose(wide.neighbors[..., 6:9], same.neighbors[..., 6:9])


def test_illumination_is_smooth_bounded_and_keeps_labels():
    rng = np.random.default_rng(3)
    xyz = np.stack(np.meshgrid(np.linspace(0, 1, 40), np.linspace(0, 1, 40), [0.0]), -1).reshape(-1, 3)
    light = illumination_field(xyz, rng, 0.4)
    assert np.all(np.abs(light - 1) <= 0.4 + 1e-9) and np.ptp(light) > 0.05
    step = np.abs(np.diff(light.reshape(40, 40), axis=0)).max()  # between grid neighbours, 1/39 apart
    assert step < 0.4 * 2 * np.pi * (1 / 39) / 0.5 + 1e-9  # slope bound of the shortest wave
    assert np.array_equal(illumination_field(xyz, rng, 0.0), np.ones(len(xyz)))
    cloud = boxes_on_floor(0)
    cloud.colors = np.full((len(cloud), 3), 0.5, np.float32)
    aug = Augmentation(rotate=False, jitter=0.0, keep_min=1.0, colour_shift=0.0, colour_dropout=0.0)
    out = aug.apply(cloud, 0.1, np.random.default_rng(0))
    assert np.ptp(out.colors[:, 0]) > 0.01 and np.allclose(out.colors[:, 0], out.colors[:, 1])  # grey stays grey
    assert np.array_equal(out.fields["instance"], cloud.fields["instance"])
    plain = Augmentation(rotate=False, jitter=0.0, keep_min=1.0, colour_shift=0.0, colour_dropout=0.0, illumination=0.0)
    assert np.array_equal(plain.apply(cloud, 0.1, np.random.default_rng(0)).colors, cloud.colors)


def test_the_config_changes_augmentation_settings_by_name():
    from lrgseg.training.train import augmentation

    assert augmentation(tiny_config([], "x", augment={"colour_dropout": 0.5})) == Augmentation(colour_dropout=0.5)
    assert (
        augmentation(tiny_config([], "x")) == Augmentation()
        and augmentation(tiny_config([], "x", augment=False)) is None
    )
    with pytest.raises(LrgsegError, match="unknown augmentation settings"):
        augmentation(tiny_config([], "x", augment={"hue": 1}))


def test_parse_source():
    assert parse_source("synth:room:0-3@0.1", 0.5) == ("synth:room:0-3", 0.1)
    assert parse_source("scans/*.laz", 0.3) == ("scans/*.laz", 0.3)
    for bad in ("a.ply@-1", "a.ply@0", "a.ply@nan", "a.ply@inf", "a.ply@fine"):
        with pytest.raises(LrgsegError, match="must be a positive voxel size"):
            parse_source(bad, 0.1)


def test_train_refuses_settings_that_cannot_train_in_one_line(tmp_path, capsys):
    for flags, message in (
        (["--voxel-size", "0"], "--voxel-size 0: must be a positive number"),
        (["--voxel-size", "nan"], "--voxel-size nan: must be a positive number"),
        (["--lr", "-1"], "--lr -1.0: must be a finite number above 0"),
        (["--lr", "nan"], "--lr nan: must be a finite number above 0"),
    ):
        code, _, err = run(capsys, "train", "synth:tabletop:0-0", "--out", tmp_path / "run", *flags)
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, (flags, err)
        assert not (tmp_path / "run").exists()


def test_learning_rate_is_constant_then_anneals_to_zero_over_the_last_epochs():
    config = TrainConfig(sources=[], epochs=4, learning_rate=1e-3, anneal_epochs=2)
    assert _learning_rate(config, 0, 0.5) == _learning_rate(config, 1, 0.99) == 1e-3
    assert _learning_rate(config, 2, 0.0) == pytest.approx(1e-3)
    assert _learning_rate(config, 3, 0.0) == pytest.approx(5e-4)  # half way through the annealing
    assert _learning_rate(config, 3, 1.0) == pytest.approx(0.0, abs=1e-12)
    steps = [_learning_rate(config, e, p) for e in (2, 3) for p in np.linspace(0, 1, 10, endpoint=False)]
    assert all(a > b for a, b in zip(steps, steps[1:]))
    assert _learning_rate(TrainConfig(sources=[], epochs=4), 3, 0.9) == 1e-3  # off by default


def test_tiny_training_run_gives_a_checkpoint_the_engine_loads(tmp_path):
    from lrgseg import io
    from lrgseg.pipeline import segment

    scans = tmp_path / "scans"
    scans.mkdir()
    for s in range(2):
        io.write(boxes_on_floor(s), scans / f"boxes{s}.npz")
    config = tiny_config(
        [f"{scans}/*.npz@0.1"],
        tmp_path / "run",
        validation=[f"{scans}/boxes0.npz@0.1"],
        epochs=2,
        max_samples_per_scene=200,
        reach=2,
        simulation_reach=1,
        anneal_epochs=1,
        normal_reach=2,
    )
    model_path = train(config, log=lambda line: None)
    stored = load_checkpoint(model_path).model.config
    assert stored.reach == 2  # the model runs with reach, not simulation_reach
    assert stored.normal_reach == 2  # and with the normals it was trained on
    assert stored.plane_distance  # new networks get the plane-distance input by default
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == [1, 2] and all(np.isfinite(r["train_loss"]) for r in log)
    assert "val_add_acc" in log[-1]
    saved = TrainConfig.load(tmp_path / "run" / "config.json")
    assert saved.sources == config.sources
    labels = segment(io.read(scans / "boxes1.npz"), voxel_size=0.1, model=model_path, device="cpu")
    assert labels.dtype == np.int32 and len(labels) == 27000 and labels.min() >= 0
    # Resuming a finished run trains nothing more and keeps the checkpoint loadable.
    config.epochs = 2
    train(config, resume=True, log=lambda line: None)
    assert len((tmp_path / "run" / "log.jsonl").read_text().splitlines()) == 2


def test_train_command_options_override_the_config_file(tmp_path, capsys):
    from lrgseg import io

    io.write(boxes_on_floor(0), tmp_path / "boxes.npz")
    tiny_config([f"{tmp_path}/boxes.npz@0.1"], tmp_path / "ignored", epochs=3).save(tmp_path / "tiny.json")
    code, out, _ = run(
        capsys,
        "train",
        "--config",
        tmp_path / "tiny.json",
        "--out",
        tmp_path / "run",
        "--epochs",
        "1",
        "--anneal-epochs",
        "1",
        "--lr",
        "0.002",
    )
    assert code == 0 and out.strip() == str(tmp_path / "run" / "model.pt")
    saved = TrainConfig.load(tmp_path / "run" / "config.json")
    assert (saved.epochs, saved.anneal_epochs, saved.learning_rate) == (1, 1, 0.002)
    assert saved.encoder_widths == [16, 16, 32]  # the rest comes from the file
    load_checkpoint(tmp_path / "run" / "model.pt")
    code, out, err = run(
        capsys,
        "train",
        "--config",
        tmp_path / "tiny.json",
        "--out",
        tmp_path / "tuned",
        "--epochs",
        "1",
        "--init",
        tmp_path / "run" / "model.pt",
        "-q",
    )
    assert code == 0 and TrainConfig.load(tmp_path / "tuned" / "config.json").init == str(tmp_path / "run" / "model.pt")
    assert out.strip() == str(tmp_path / "tuned" / "model.pt") and err == ""  # -q: the path, nothing else


def test_fine_tuning_starts_from_a_network_and_keeps_its_settings(tmp_path):
    """``init`` continues a trained network: same shape and input settings (whatever the config says),
    new weights, and a saved config that records what actually ran."""
    import torch

    from lrgseg import io

    io.write(boxes_on_floor(0), tmp_path / "boxes.npz")
    source = [f"{tmp_path}/boxes.npz@0.1"]
    quiet = {"log": lambda line: None}
    base_path = train(tiny_config(source, tmp_path / "base", normal_reach=2, reach=2, simulation_reach=1), **quiet)
    base = load_checkpoint(base_path).model
    tuned_path = train(
        tiny_config(
            source,
            tmp_path / "tuned",
            init=str(base_path),
            encoder_widths=(8, 8),
            normal_reach=1,
            reach=1,
            learning_rate=1e-2,
        ),
        **quiet,
    )
    tuned = load_checkpoint(tuned_path).model
    assert tuned.config == base.config  # shape, reach, normals and class priors all come from init
    assert any(not torch.equal(base.state_dict()[k], tuned.state_dict()[k]) for k in base.state_dict())
    saved = TrainConfig.load(tmp_path / "tuned" / "config.json")
    assert (saved.init, saved.encoder_widths, saved.normal_reach, saved.reach) == (str(base_path), [16, 16, 32], 2, 2)
    with pytest.raises(LrgsegError, match="no such file"):
        train(tiny_config(source, tmp_path / "bad", init=str(tmp_path / "missing.pt")), **quiet)
    # init_settings change the start's input settings; init_share blends its weights back in (WiSE-FT)
    blended_path = train(
        tiny_config(
            source,
            tmp_path / "blend",
            init=str(base_path),
            learning_rate=1e-2,
            init_share=0.25,
            init_settings={"colour_scale": 0.5, "min_points": 25},
        ),
        **quiet,
    )
    plain_path = train(
        tiny_config(
            source,
            tmp_path / "plain",
            init=str(base_path),
            learning_rate=1e-2,
            init_share=0.0,
            init_settings={"colour_scale": 0.5, "min_points": 25},
        ),
        **quiet,
    )
    blended, plain = load_checkpoint(blended_path).model, load_checkpoint(plain_path).model
    assert (blended.config.colour_scale, blended.config.min_points) == (0.5, 25)
    for k, v in blended.state_dict().items():
        assert torch.allclose(v, 0.25 * base.state_dict()[k] + 0.75 * plain.state_dict()[k], atol=1e-6)
    with pytest.raises(LrgsegError, match="need an init network"):
        train(tiny_config(source, tmp_path / "bad", init_share=0.5), **quiet)
    with pytest.raises(LrgsegError, match=r"unknown network settings \['colour'\]"):
        train(tiny_config(source, tmp_path / "bad", init=str(base_path), init_settings={"colour": 1}), **quiet)


def test_fine_tuning_defaults_are_the_gentle_ones_and_a_config_file_leaves_them_to_init(tmp_path):
    plain, tuned = TrainConfig(sources=[]), TrainConfig(sources=[], init="default")
    assert (plain.learning_rate, plain.simulation_reach, plain.init_share) == (1e-3, plain.reach, 0.0)
    assert (tuned.learning_rate, tuned.simulation_reach, tuned.init_share) == (3e-4, 1, 0.3)
    assert TrainConfig(sources=[], init="default", learning_rate=1e-3, init_share=0.0).learning_rate == 1e-3
    (tmp_path / "c.json").write_text(json.dumps({"sources": ["synth:room:0-1"]}))
    from_file = TrainConfig.read(tmp_path / "c.json")
    assert TrainConfig(**{**from_file, "init": "default"}).init_share == 0.3  # what `train --config --init` does


def test_average_epochs_ships_the_mean_of_the_last_epochs_weights(tmp_path):
    import torch

    from lrgseg import io

    io.write(boxes_on_floor(0), tmp_path / "boxes.npz")

    def run_config(out, epochs, average):
        return tiny_config([f"{tmp_path}/boxes.npz@0.1"], tmp_path / out, epochs=epochs, average_epochs=average)

    quiet = {"log": lambda line: None}
    first = load_checkpoint(train(run_config("plain", 1, 1), **quiet)).model.state_dict()
    second = load_checkpoint(train(run_config("plain", 2, 1), resume=True, **quiet)).model.state_dict()
    averaged = load_checkpoint(train(run_config("avg", 2, 2), **quiet)).model.state_dict()
    assert any(not torch.equal(first[k], second[k]) for k in first)
    for k in averaged:
        assert torch.allclose(averaged[k], (first[k] + second[k]) / 2, atol=1e-6)
    with pytest.raises(LrgsegError, match="average_epochs 3"):
        train(run_config("bad", 2, 3), **quiet)


def test_a_run_folder_is_continued_or_replaced_only_when_asked_and_a_failed_run_leaves_none(tmp_path, capsys):
    """A second run into a run's folder is refused (it trained on the first run's samples, shards
    being named by position); --force starts over, --resume needs a state and the same samples; a
    run that fails before its first epoch leaves no folder; bad sources and --init exit 2."""
    from lrgseg import io

    for s in range(2):
        io.write(boxes_on_floor(s), tmp_path / f"boxes{s}.npz")
    quiet = {"log": lambda line: None}
    first = tiny_config([f"{tmp_path}/boxes0.npz@0.1"], tmp_path / "run", epochs=1)
    train(first, **quiet)
    other = tiny_config([f"{tmp_path}/boxes1.npz@0.1"], tmp_path / "run", epochs=1)
    with pytest.raises(LrgsegError, match="already holds a run"):
        train(other, **quiet)
    train(other, force=True, **quiet)
    assert TrainConfig.load(tmp_path / "run" / "config.json").sources == other.sources
    assert len((tmp_path / "run" / "log.jsonl").read_text().splitlines()) == 1  # the old log went too
    with pytest.raises(LrgsegError, match="other sources or settings"):
        train(tiny_config([f"{tmp_path}/boxes0.npz@0.1"], tmp_path / "run", epochs=2), resume=True, **quiet)
    saved = (tmp_path / "run" / "config.json").read_bytes()
    wider = tiny_config(other.sources, tmp_path / "run", epochs=2, head_widths=(24, 12))
    with pytest.raises(LrgsegError, match="made with other head_widths"):
        train(wider, resume=True, **quiet)
    assert (tmp_path / "run" / "config.json").read_bytes() == saved  # the run is left as it was
    with pytest.raises(LrgsegError, match="no state.pt to resume"):
        train(tiny_config(first.sources, tmp_path / "new"), resume=True, **quiet)
    with pytest.raises(LrgsegError, match="no field 'nope'"):
        train(tiny_config(first.sources, tmp_path / "failed", field="nope"), **quiet)
    assert not (tmp_path / "new").exists() and not (tmp_path / "failed").exists()
    for args, message in (
        (["synth:foo:0-1"], "unknown scene kind 'foo'"),
        (["synth:tabletop:3-1"], "FIRST <= LAST"),
        ([first.sources[0], "--init", "bogus"], "--init 'bogus': no such file"),
    ):
        code, _, err = run(capsys, "train", *args, "--out", tmp_path / "bad", "--epochs", "1")
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "bad").exists()


def test_resume_needs_only_the_run_folder(tmp_path, capsys):
    from lrgseg import io

    io.write(boxes_on_floor(0), tmp_path / "boxes.npz")
    tiny_config([f"{tmp_path}/boxes.npz@0.1"], tmp_path / "run", epochs=1).save(tmp_path / "tiny.json")
    code, _, err = run(capsys, "train", "--config", tmp_path / "tiny.json", "-q")
    assert code == 0, err
    code, _, err = run(capsys, "train", "--out", tmp_path / "run", "--resume", "--epochs", "2", "-q")
    assert code == 0, err
    assert TrainConfig.load(tmp_path / "run" / "config.json").epochs == 2
    assert len((tmp_path / "run" / "log.jsonl").read_text().splitlines()) == 2
