"""The bundled network on a few small scans: it loads, is deterministic, and segments known scenes well.

Floors sit well below the figures measured when the model was bundled (see lrgseg/models/MODEL_CARD.md):
synthetic table-top seed 101 scored 1.0 on every metric, mOSD test0 ARI .972 / mIoU .865.
"""

import numpy as np
import pytest
import torch

from lrgseg.api import BUNDLED_MODELS, default_model_path, load_model, segment
from lrgseg.metrics import evaluate_scan
from lrgseg.model import load_checkpoint

pytestmark = pytest.mark.skipif(not default_model_path().is_file(), reason="bundled model not installed")


def test_bundled_checkpoint_describes_itself():
    checkpoint = load_checkpoint(default_model_path())
    config = checkpoint.model.config
    assert config.region_radius > 0 and 0 < config.add_prior < 1 and 0 < config.remove_prior < 1
    assert checkpoint.meta["train_config"]["sources"][0].startswith("synth:")  # synthetic data only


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


def test_rgbd_is_the_bundled_weights_with_rgbd_settings(shared_data):
    from lrgseg.io import read

    default, rgbd = load_model("default", "cpu")[0].model, load_model("rgbd", "cpu")[0].model
    assert rgbd.config.colour_scale == BUNDLED_MODELS["rgbd"]["colour_scale"] < 1 == default.config.colour_scale
    assert rgbd.config.normal_reach == BUNDLED_MODELS["rgbd"]["normal_reach"] > 1 == default.config.normal_reach
    assert all(torch.equal(a, b) for a, b in zip(default.state_dict().values(), rgbd.state_dict().values()))
    cloud = read(shared_data / "mosd" / "test" / "test0.ply")
    labels = segment(cloud, voxel_size=0.005, device="cpu", model="rgbd")
    s = evaluate_scan(cloud.xyz, np.asarray(cloud.fields["instance"]), labels, 0.005)
    assert s["ari"] > 0.8 and s["rcl"] >= 2 / 3
