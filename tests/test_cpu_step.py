"""The numpy form of one region's step (lrgseg.grow.cpu_step) gives what the torch network gives."""

import dataclasses

import numpy as np
import pytest
import torch
from conftest import two_boxes

from lrgseg.cloud import PointCloud
from lrgseg.core.features import prepare_scan
from lrgseg.grow.cpu_step import _layers, _pooled, _quantile_90, _run
from lrgseg.grow.engine import GrowContext, Region
from lrgseg.grow.models import load_model
from lrgseg.grow.network import LRGNet, ModelConfig
from lrgseg.grow.search import NetworkPolicy, segment_scan

TINY = ModelConfig(encoder_widths=(16, 16, 32), head_widths=(16,), inlier_points=32, neighbor_points=32)


def _scan():
    xyz, colors = two_boxes(4000)
    return prepare_scan(PointCloud.from_arrays(xyz, colors=colors), 0.05)


@pytest.mark.parametrize(
    "settings",
    [{}, {"plane_distance": True, "region_radius": 3.0}, {"plane_distance": True, "colour_scale": 0.4}],
    ids=["plain", "plane+radius", "plane+colour"],
)
def test_one_region_step_is_the_torch_step(settings):
    """For regions below, at and above the sample sizes, the policy's numpy step (used for one region
    on the CPU) gives the torch step's probabilities, from the same random draws."""
    scan = _scan()
    torch.manual_seed(0)
    model = LRGNet(dataclasses.replace(TINY, **settings)).eval()
    policy = NetworkPolicy(model, torch.device("cpu"), scan.features)
    assert policy.cpu_step is not None
    for members, frontier in ((np.arange(0, 20), np.arange(20, 30)), (np.arange(0, 900, 3), np.arange(1, 400, 2))):
        region = Region(members=members, frontier=frontier, rejected=members[:0], recent=[members[-7:]])
        fast = policy(GrowContext(scan), [region], np.random.default_rng(1))[0]
        cpu_step, policy.cpu_step = policy.cpu_step, None
        slow = policy(GrowContext(scan), [region], np.random.default_rng(1))[0]
        policy.cpu_step = cpu_step
        assert np.array_equal(fast.candidates, slow.candidates)
        assert np.allclose(fast.p_add, slow.p_add, atol=1e-6)
        assert np.allclose(fast.p_remove, slow.p_remove, atol=1e-6)


def test_greedy_growing_gives_the_torch_labels():
    """Greedy growing with the bundled network: the same labels from either form of the step."""
    scan = _scan()
    checkpoint, device = load_model("default", "cpu")
    policy = NetworkPolicy(checkpoint.model, device, scan.features)
    fast, _ = segment_scan(GrowContext(scan, reach=policy.reach), policy)
    policy.cpu_step = None
    slow, _ = segment_scan(GrowContext(scan, reach=policy.reach), policy)
    assert len(np.unique(fast)) > 1
    assert np.array_equal(fast, slow)


def test_quantile_90_is_torch_quantile():
    rng = np.random.default_rng(0)
    for n in (1, 2, 9, 10, 11, 256):
        for values in (rng.random(n).astype(np.float32) * 10, np.round(rng.random(n) * 3).astype(np.float32)):
            expected = torch.quantile(torch.from_numpy(values), 0.9).item()
            assert _quantile_90(values) == np.float32(expected)


@pytest.mark.parametrize("config", [TINY, ModelConfig()], ids=["one late layer", "default widths"])
def test_pooling_before_the_last_bias_and_relu_is_exact(config):
    """The late encoder's last bias and ReLU applied after the max-pool give the pooled rows to the
    bit (both are monotone), whatever the signs of the products and biases."""
    torch.manual_seed(3)
    layers = _layers(LRGNet(config).inlier_encoder.late)
    rng = np.random.default_rng(3)
    for rows in (1, 2, 31, 256):
        x = rng.normal(size=(rows, config.encoder_widths[config.skip_layer])).astype(np.float32)
        assert np.array_equal(_pooled(layers, x), _run(layers, x.copy()).max(axis=0))
