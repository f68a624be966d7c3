"""The bundled network on a few small scans: it loads, is deterministic, and segments known scenes well.

Floors sit well below the figures measured when the model was bundled (see lrgseg/models/MODEL_CARD.md):
synthetic table-top seed 101 scored 1.0 on every metric, mOSD test0 ARI .972 / mIoU .865.
"""

import dataclasses

import numpy as np
import pytest
import torch

from lrgseg.evaluation.scores import evaluate_scan
from lrgseg.grow.models import BUNDLED_MODELS, bundled_model_path, load_model
from lrgseg.grow.network import load_checkpoint
from lrgseg.pipeline import Segmenter, segment

pytestmark = pytest.mark.skipif(not bundled_model_path("default").is_file(), reason="bundled model not installed")


@pytest.mark.parametrize("name", sorted(BUNDLED_MODELS))
def test_bundled_checkpoints_describe_themselves(name):
    checkpoint = load_checkpoint(bundled_model_path(name))
    config = checkpoint.model.config
    assert config.region_radius > 0 and 0 < config.add_prior < 1 and 0 < config.remove_prior < 1
    sources = checkpoint.meta["train_config"]["sources"]
    assert sources and all(s.startswith("synth:") for s in sources)  # synthetic data only


@pytest.mark.parametrize(
    ("name", "recipe"), [("default", "recipe.json"), ("rgbd", "recipe-rgbd.json"), ("rooms", "recipe-rooms.json")]
)
def test_each_bundled_network_records_the_recipe_shipped_beside_it(name, recipe):
    """``lrgseg train --config lrgseg/models/RECIPE`` is the run the checkpoint says made it (the network's
    shape comes from an init network where there is one, so it is not compared)."""
    import json
    from dataclasses import asdict

    from lrgseg.training.train import NETWORK_FIELDS, TrainConfig

    stored = load_checkpoint(bundled_model_path(name)).meta["train_config"]
    written = asdict(TrainConfig(**json.loads((bundled_model_path(name).parent / recipe).read_text())))
    skip = {"out", *NETWORK_FIELDS} if written["init"] else {"out"}
    assert {k: v for k, v in written.items() if k not in skip and k in stored} == {
        k: v for k, v in stored.items() if k not in skip and k in written
    }


def test_bundled_model_on_a_held_out_synthetic_tabletop():
    from lrgseg.synth import generate_scene

    cloud = generate_scene("tabletop", 101)  # training used seeds >= 1000
    labels = segment(cloud, voxel_size=0.005, device="cpu")
    s = evaluate_scan(cloud.xyz, cloud.fields["instance"], labels, 0.005)
    assert s["ari"] > 0.9 and s["miou"] > 0.8
    assert np.array_equal(labels, segment(cloud, voxel_size=0.005, device="cpu"))


def test_bundled_model_on_a_real_kinect_scan(shared_data):
    from lrgseg.io import read

    cloud = read(shared_data / "mosd" / "test" / "test0.ply")
    labels = segment(cloud, voxel_size=0.005, device="cpu")
    s = evaluate_scan(cloud.xyz, np.asarray(cloud.fields["instance"]), labels, 0.005)
    assert s["ari"] > 0.8 and s["rcl"] >= 2 / 3


def test_rgbd_is_a_fine_tuned_default_that_carries_its_rgbd_settings(shared_data):
    from lrgseg.io import read

    default, rgbd = load_model("default", "cpu")[0].model, load_model("rgbd", "cpu")[0].model
    settings = ("colour_scale", "normal_reach", "min_points", "join_min_points")
    assert [getattr(rgbd.config, name) for name in settings] == [0.3, 2, 40, 2000]
    assert [getattr(default.config, name) for name in settings] == [1.0, 1, 10, 0]
    same_shape = dataclasses.replace(rgbd.config, colour_scale=1.0, normal_reach=1, min_points=10, join_min_points=0)
    assert same_shape == default.config  # same network and priors; only the weights moved
    assert any(not torch.equal(a, b) for a, b in zip(default.state_dict().values(), rgbd.state_dict().values()))
    assert Segmenter(model="rgbd").min_points == 40 and Segmenter(method="smoothness", model="rgbd").min_points == 10
    assert Segmenter(model="rgbd").join_min_points == 2000 and Segmenter(model="default").join_min_points == 0
    assert Segmenter(method="smoothness", model="rgbd").join_min_points == 0
    cloud = read(shared_data / "mosd" / "test" / "test0.ply")
    labels = segment(cloud, voxel_size=0.005, device="cpu", model="rgbd")
    s = evaluate_scan(cloud.xyz, np.asarray(cloud.fields["instance"]), labels, 0.005)
    assert s["ari"] > 0.8 and s["rcl"] >= 2 / 3


def test_rooms_is_a_fine_tuned_rgbd_that_brings_its_knn_normals():
    rgbd, rooms = load_model("rgbd", "cpu")[0].model, load_model("rooms", "cpu")[0].model
    assert rooms.config.normals_k == 15 and rgbd.config.normals_k == 0
    assert dataclasses.replace(rooms.config, normals_k=0) == rgbd.config  # same shape, priors and settings
    assert Segmenter(model="rooms").normals_k == 15 and Segmenter(model="rooms", normals_k=0).normals_k == 0
