"""The growing engine, the search strategies and the checkpoint file, independent of a trained model."""

import dataclasses

import numpy as np
import pytest
import torch

from lrgseg.cloud import PointCloud
from lrgseg.core.features import prepare_scan
from lrgseg.errors import LrgsegError
from lrgseg.evaluation.scores import evaluate_scan
from lrgseg.grow.engine import GrowContext, csr_neighbors
from lrgseg.grow.network import LRGNet, ModelConfig, load_checkpoint, save_checkpoint
from lrgseg.grow.postprocess import renumber_by_first_point
from lrgseg.grow.search import STRATEGIES, NetworkPolicy, segment_scan
from lrgseg.pipeline import Segmenter, segment

TINY = ModelConfig(encoder_widths=(16, 16, 32), head_widths=(16,), inlier_points=32, neighbor_points=32)


def _rect(rng, n, origin, u, v):
    a = rng.uniform(0, 1, (n, 2))
    return origin + a[:, :1] * np.asarray(u) + a[:, 1:] * np.asarray(v)


def boxes_on_floor(seed: int = 0) -> PointCloud:
    """A floor with two closed boxes standing on it, touching the floor (instances 0, 1, 2)."""
    rng = np.random.default_rng(seed)
    parts = [_rect(rng, 12000, [0, 0, 0], [2, 0, 0], [0, 2, 0])]
    labels = [np.zeros(12000, np.int32)]
    for k, (x, y, s) in enumerate([(0.3, 0.3, 0.4), (1.2, 1.0, 0.5)]):
        o = np.array([x, y, 0.0])
        faces = [
            (o + [0, 0, s], [s, 0, 0], [0, s, 0]),
            (o, [s, 0, 0], [0, 0, s]),
            (o + [0, s, 0], [s, 0, 0], [0, 0, s]),
            (o, [0, s, 0], [0, 0, s]),
            (o + [s, 0, 0], [0, s, 0], [0, 0, s]),
        ]
        for f in faces:
            parts.append(_rect(rng, 1500, *f))
            labels.append(np.full(1500, k + 1, np.int32))
    return PointCloud.from_arrays(np.concatenate(parts), instance=np.concatenate(labels))


def test_csr_neighbours_matches_rows():
    scan = prepare_scan(boxes_on_floor(), 0.05)
    rows = np.array([0, 5, 17])
    expected = np.concatenate([scan.neighbors[r].indices for r in rows])
    assert np.array_equal(csr_neighbors(scan.neighbors.indptr, scan.neighbors.indices, rows), expected)


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_oracle_reproduces_ground_truth(strategy):
    cloud = boxes_on_floor()
    labels = segment(cloud, voxel_size=0.05, method="oracle", truth_field="instance", search=strategy)
    s = evaluate_scan(cloud.xyz, cloud.fields["instance"], labels, 0.05)  # on the voxel points grown
    assert s["ari"] > 0.999 and s["miou"] > 0.999 and s["prc"] == 1.0 and s["rcl"] == 1.0


def test_oracle_with_noise_on_synthetic_room():
    from lrgseg.synth import generate_scene

    cloud = generate_scene("room", 5)
    labels = segment(cloud, voxel_size=0.1, method="oracle", truth_field="instance")
    s = evaluate_scan(cloud.xyz, cloud.fields["instance"], labels, 0.1)
    # Instances split by occlusion into disconnected pieces cannot be grown as one region, so some
    # instances come out in pieces (ARI suffers), but every instance is found and regions stay pure.
    assert s["rcl"] == 1.0 and s["miou"] > 0.9 and s["nmi"] > 0.9


def test_reach_two_bridges_a_one_voxel_gap():
    """A floor cut by a one-voxel-wide empty stripe: the 26-adjacency sees two pieces, reach 2 one."""
    from lrgseg.core.voxel import cube_offsets
    from lrgseg.grow.search import OraclePolicy

    assert len(cube_offsets(1)) == 26 and len(cube_offsets(2)) == 124
    g = np.arange(40) * 0.05
    xy = np.array([(x, y) for x in g for y in g if abs(x - 1.0) > 0.01])  # the column x = 1.0 is missing
    cloud = PointCloud.from_arrays(np.column_stack([xy, np.zeros(len(xy))]), instance=np.zeros(len(xy), np.int32))
    scan = prepare_scan(cloud, 0.05)
    oracle = OraclePolicy(np.zeros(len(scan), np.int64))
    pieces = {reach: len(segment_scan(GrowContext(scan, reach=reach), oracle)[1]) for reach in (1, 2)}
    assert pieces == {1: 2, 2: 1}


def _policy(scan, seed=0):
    torch.manual_seed(seed)
    return NetworkPolicy(LRGNet(TINY), torch.device("cpu"), scan.features)


def _split_floor(cloud, scan, truth):
    """The ground truth with the floor (instance 0) cut in two at x = 1 (label 3 for the far half)."""
    labels = truth.copy()
    labels[(truth == 0) & (cloud.xyz[scan.grid.kept, 0] >= 1.0)] = 3
    return labels


def test_join_split_regions_joins_the_parts_of_one_instance_only():
    """With oracle decisions, the two floor halves are joined and the boxes on it stay apart."""
    from lrgseg.grow.postprocess import join_split_regions
    from lrgseg.grow.search import OraclePolicy

    cloud = boxes_on_floor()
    scan = prepare_scan(cloud, 0.05)
    truth = cloud.fields["instance"][scan.grid.kept]
    split = _split_floor(cloud, scan, truth)
    joined = join_split_regions(GrowContext(scan), OraclePolicy(truth), split, 50, rng=np.random.default_rng(0))
    assert len(np.unique(joined)) == 3
    assert all(len(np.unique(joined[truth == k])) == 1 for k in range(3))
    # Too small to be tested: nothing is joined.
    big = int(np.bincount(split).max()) + 1
    unchanged = join_split_regions(GrowContext(scan), OraclePolicy(truth), split, big, rng=np.random.default_rng(0))
    assert np.array_equal(unchanged, split)


def test_join_split_regions_keeps_unlabelled_points_and_reads_edges_in_chunks():
    from lrgseg.grow.postprocess import _touching_borders, join_split_regions
    from lrgseg.grow.search import OraclePolicy

    cloud = boxes_on_floor()
    scan = prepare_scan(cloud, 0.05)
    truth = cloud.fields["instance"][scan.grid.kept]
    split = _split_floor(cloud, scan, truth)
    split[:5] = -1
    joined = join_split_regions(GrowContext(scan), OraclePolicy(truth), split, 50, rng=np.random.default_rng(0))
    assert np.array_equal(joined < 0, split < 0)
    big = split >= 0
    whole = _touching_borders(GrowContext(scan), split, big, 1)
    chunked = _touching_borders(GrowContext(scan), split, big, 1, chunk=97)
    assert whole.keys() == chunked.keys() and (0, 3) in whole and (0, 1) in whole
    assert all(np.array_equal(whole[k], chunked[k]) for k in whole)
    assert all(np.all(split[points] == b) for (a, b), points in whole.items())


def test_segment_joins_with_the_given_size():
    """``join_min_points`` reaches the join through the API; the oracle's regions need no join."""
    cloud = boxes_on_floor()
    plain = segment(cloud, voxel_size=0.05, method="oracle", truth_field="instance")
    joined = segment(cloud, voxel_size=0.05, method="oracle", truth_field="instance", join_min_points=50)
    assert np.array_equal(plain, joined)
    with pytest.raises(LrgsegError, match="join_min_points -1"):
        segment(cloud, voxel_size=0.05, method="oracle", truth_field="instance", join_min_points=-1)


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_strategies_run_and_are_reproducible(strategy):
    scan = prepare_scan(boxes_on_floor(), 0.1)
    runs = []
    for _ in range(2):
        labels, regions = segment_scan(
            GrowContext(scan), _policy(scan), strategy=strategy, seed=7, restarts=3, beam_width=2
        )
        runs.append(labels)
        assert all(r.done for r in regions)
        assert labels.dtype == np.int32 and labels.min() >= -1
    assert np.array_equal(runs[0], runs[1])


def test_stochastic_strategies_depend_on_seed():
    scan = prepare_scan(boxes_on_floor(), 0.1)
    a, _ = segment_scan(GrowContext(scan), _policy(scan), strategy="restart-np", seed=1, restarts=2)
    b, _ = segment_scan(GrowContext(scan), _policy(scan), strategy="restart-np", seed=2, restarts=2)
    assert not np.array_equal(a, b)


def test_the_checkpoint_sets_the_growing_reach(tmp_path):
    from dataclasses import replace

    path = tmp_path / "reach.pt"
    save_checkpoint(LRGNet(replace(TINY, reach=2)), path)
    scan = prepare_scan(boxes_on_floor(), 0.05)
    assert NetworkPolicy(load_checkpoint(path).model, torch.device("cpu"), scan.features).reach == 2


def test_checkpoint_round_trip(tmp_path):
    model = LRGNet(TINY)
    path = tmp_path / "m.pt"
    save_checkpoint(model, path, {"note": "tiny"})
    loaded = load_checkpoint(path)
    assert loaded.model.config == TINY and loaded.meta["note"] == "tiny" and len(loaded.digest) == 64
    x, y = torch.randn(2, 32, TINY.num_features), torch.randn(2, 32, TINY.num_features)
    with torch.no_grad():
        for a, b in zip(model.eval()(x, y), loaded.model(x, y)):
            assert torch.equal(a, b)


def test_checkpoint_refuses_foreign_and_mismatched_files(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(LrgsegError, match="not an lrgseg model"):
        load_checkpoint(bad)
    path = tmp_path / "m.pt"
    save_checkpoint(LRGNet(TINY), path)
    payload = torch.load(path, weights_only=True)
    payload["config"]["feature_columns"] = ["x", "y", "z"]
    torch.save(payload, path)
    with pytest.raises(LrgsegError, match="expects features"):
        load_checkpoint(path)
    payload["version"] = 99
    torch.save(payload, path)
    with pytest.raises(LrgsegError, match="version 99"):
        load_checkpoint(path)


@pytest.mark.parametrize("plane", [False, True])
def test_split_head_equals_concatenated_layer(plane):
    """The split first head layer is exactly a linear layer on [global, point feature], and scoring
    any points with a sample's frame gives what the batched forward pass gives."""
    model = LRGNet(dataclasses.replace(TINY, plane_distance=plane)).eval()
    x, y = torch.randn(3, 32, TINY.num_features), torch.randn(3, 32, TINY.num_features)
    g, _, nb_early, frame = model.global_feature(x, y)
    head = model.add_head
    weight = torch.cat([head.global_proj.weight, head.point_proj.weight], dim=1)
    joined = torch.cat([g[:, None].expand(-1, 32, -1), nb_early], dim=-1) @ weight.T + head.global_proj.bias
    expected = head.rest(joined).squeeze(-1)
    assert torch.allclose(model(x, y)[1], expected, atol=1e-5)


@pytest.mark.parametrize("plane", [False, True])
@pytest.mark.parametrize("sizes", [[(5, 40), (32, 7), (50, 60)], [(5, 40)]], ids=["three", "one"])
def test_step_logits_are_the_forward_pass_on_distinct_points(plane, sizes):
    """Samples padded with duplicates (pools smaller than I or J) give, through step_logits on their
    distinct points only, the forward pass's logits: max-pooling is blind to the duplicates.  One
    sample alone (greedy growing) takes the broadcast path instead of the per-row gathers."""
    from lrgseg.grow.engine import sample_positions

    model = LRGNet(dataclasses.replace(TINY, plane_distance=plane, region_radius=4.0)).eval()
    rng = np.random.default_rng(0)
    # (members, frontier) of each sample: below, at and above the 32 points sampled
    members = [torch.randn(n, TINY.num_features) * 3 for n, _ in sizes]
    frontier = [torch.randn(m, TINY.num_features) * 3 for _, m in sizes]
    inl_pos = [torch.from_numpy(sample_positions(len(p), 32, rng)) for p in members]
    nb_pos = [torch.from_numpy(sample_positions(len(p), 32, rng)) for p in frontier]
    x = torch.stack([p[i] for p, i in zip(members, inl_pos)])
    y = torch.stack([p[i] for p, i in zip(frontier, nb_pos)])

    def owner(parts):
        return torch.arange(len(parts)).repeat_interleave(torch.tensor([len(p) for p in parts]))

    starts = np.cumsum([0] + [len(p) for p in frontier])
    sampled = torch.cat([start + i[: len(p)] for start, i, p in zip(starts, nb_pos, frontier)])
    inliers = [p[i[: len(p)]] for p, i in zip(members, inl_pos)]
    with torch.inference_mode():
        remove, add = model(x, y)
        step_rem, step_add = model.step_logits(
            model.region_frame(x),
            torch.cat(inliers),
            owner(inliers),
            torch.cat(frontier),
            owner(frontier),
            sampled,
            x.reshape(-1, TINY.num_features),  # remove candidates: the padded inlier samples
            owner(list(x)),
        )
    for b in range(len(sizes)):  # the frontier's logits, read at the sampled positions, are the add logits
        got = step_add[starts[b] : starts[b + 1]][nb_pos[b]]
        assert torch.allclose(got, add[b] + model.prior_logit("add"), atol=1e-5)
    assert torch.allclose(step_rem.reshape(len(sizes), 32), remove + model.prior_logit("remove"), atol=1e-5)


def test_network_policy_is_the_forward_pass_of_its_samples():
    """On regions whose members and frontier fit in one sample (every point is in it), the policy's
    decisions are the forward pass's probabilities for the same samples, drawn from the same stream."""
    from lrgseg.grow.engine import Region, centre, sample_indices

    scan = prepare_scan(boxes_on_floor(), 0.05)
    config = dataclasses.replace(TINY, inlier_points=256, neighbor_points=256, plane_distance=True, region_radius=3.0)
    torch.manual_seed(0)
    model = LRGNet(config).eval()
    policy = NetworkPolicy(model, torch.device("cpu"), scan.features)
    regions = []
    for members, frontier in ((np.arange(0, 300, 3), np.arange(1, 160, 2)), (np.arange(500, 756), np.arange(900, 920))):
        regions.append(Region(members=members, frontier=frontier, rejected=members[:0], recent=[members[-30:]]))
    rng = np.random.default_rng(5)
    decisions = policy(GrowContext(scan), regions, rng)
    again = np.random.default_rng(5)
    feats = torch.from_numpy(scan.features.astype(np.float32))
    x, y, samples = [], [], []
    for r in regions:
        inl, nb = sample_indices(r.members, 256, again), sample_indices(r.frontier, 256, again)
        samples.append((inl, nb))
        med = torch.from_numpy(centre(scan.features, r.members).astype(np.float32))
        x.append(feats[inl] - med)
        y.append(feats[nb] - med)
    with torch.inference_mode():
        remove, add = model(torch.stack(x), torch.stack(y))
    assert rng.random() == again.random()  # the same draws, in the same order
    for b, (r, d, (inl, nb)) in enumerate(zip(regions, decisions, samples)):
        # every point is in its sample: read each one's logit where it was drawn
        add_rows = [np.flatnonzero(nb == p)[0] for p in r.frontier]
        remove_rows = [np.flatnonzero(inl == c)[0] for c in d.candidates]
        expected_add = torch.sigmoid(add[b, add_rows] + model.prior_logit("add")).double().numpy()
        expected_remove = torch.sigmoid(remove[b, remove_rows] + model.prior_logit("remove")).double().numpy()
        assert np.array_equal(d.candidates, r.members[-30:])
        assert np.allclose(d.p_add, expected_add, atol=1e-6)
        assert np.allclose(d.p_remove, expected_remove, atol=1e-6)


def test_quantile_90_is_torch_quantile():
    from lrgseg.grow.network import _quantile_90

    values = torch.rand(50, 256) * 10
    values[::2] = values[::2].round()  # ties
    for n in (1, 2, 9, 10, 11, 256):
        assert torch.equal(_quantile_90(values[:, :n]), torch.quantile(values[:, :n], 0.9, dim=-1))


def test_colour_scale_is_the_same_network_on_lower_contrast_colour(tmp_path):
    """A checkpoint loaded with ``colour_scale`` k gives, on any inputs, what the stored network gives
    with the (region-centred) colour columns multiplied by k; the weights are untouched."""
    model = LRGNet(dataclasses.replace(TINY, plane_distance=True)).eval()
    path = tmp_path / "m.pt"
    save_checkpoint(model, path)
    scaled = load_checkpoint(path, overrides={"colour_scale": 0.3}).model
    assert scaled.config.colour_scale == 0.3 and load_checkpoint(path).model.config.colour_scale == 1.0
    x, y = torch.randn(2, 32, TINY.num_features), torch.randn(2, 32, TINY.num_features)
    low_x, low_y = x.clone(), y.clone()
    low_x[..., 3:6] *= 0.3
    low_y[..., 3:6] *= 0.3
    with torch.no_grad():
        for a, b in zip(scaled(x, y), model(low_x, low_y)):
            assert torch.allclose(a, b, atol=1e-6)
        assert not torch.allclose(scaled(x, y)[1], model(x, y)[1])
    assert set(scaled.state_dict()) == set(model.state_dict())  # the gain is a setting, not a weight


def test_scans_are_prepared_with_the_networks_normal_block(tmp_path):
    """A network stored with ``normal_reach`` 2 gets 5x5x5-voxel normals from ``segment``, and a scan
    prepared otherwise is refused rather than silently fed normals it was not made for."""
    path = tmp_path / "m.pt"
    save_checkpoint(LRGNet(dataclasses.replace(TINY, normal_reach=2)), path)
    segmenter = Segmenter(model=path, device="cpu", voxel_size=0.1)
    assert segmenter.normal_reach == 2 and Segmenter(method="smoothness", model=path).normal_reach == 1
    cloud = boxes_on_floor()
    with pytest.raises(LrgsegError, match="expects 5\\^3; prepare it with Segmenter.prepare"):
        segmenter.policy(prepare_scan(cloud, 0.1))
    scan = segmenter.prepare(cloud).scan
    assert scan.normal_reach == 2 and not np.allclose(np.abs(scan.normals), np.abs(prepare_scan(cloud, 0.1).normals))
    expected = scan.grid.expand(segmenter.segment_scan(scan))
    assert np.array_equal(segment(cloud, voxel_size=0.1, model=path, device="cpu"), renumber_by_first_point(expected))


def test_plane_distance_is_the_height_above_the_inliers_plane():
    """Inliers on a tilted plane: a point on it reads 0, a point 3 voxels off it reads 3 / PLANE_CLIP."""
    from lrgseg.grow.network import PLANE_CLIP

    model = LRGNet(dataclasses.replace(TINY, plane_distance=True))
    rng = np.random.default_rng(0)
    u, v = np.array([1.0, 0, 1.0]) / np.sqrt(2), np.array([0, 1.0, 0])
    normal = np.cross(u, v)
    xyz = rng.uniform(-20, 20, (32, 1)) * u + rng.uniform(-20, 20, (32, 1)) * v
    inliers = torch.zeros(1, 32, TINY.num_features)
    inliers[0, :, :3] = torch.from_numpy(xyz)
    frame = model.region_frame(inliers)
    probe = torch.zeros(1, 2, TINY.num_features)
    probe[0, 0, :3] = torch.from_numpy(5 * u)
    probe[0, 1, :3] = torch.from_numpy(5 * u + 3 * normal)
    column = model._inputs(probe, frame)[0, :, -1]
    assert torch.allclose(column, torch.tensor([0.0, 3 / PLANE_CLIP]), atol=1e-4)


def test_renumber_by_first_point_keeps_minus_one():
    assert renumber_by_first_point(np.array([5, -1, 5, 2, 9, 2])).tolist() == [0, -1, 0, 1, 2, 1]


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_gives_the_cpu_labels():
    scan = prepare_scan(boxes_on_floor(), 0.1)
    torch.manual_seed(0)
    model = LRGNet(TINY)
    cpu, _ = segment_scan(GrowContext(scan), NetworkPolicy(model, torch.device("cpu"), scan.features))
    gpu, _ = segment_scan(GrowContext(scan), NetworkPolicy(model.cuda(), torch.device("cuda"), scan.features))
    assert (cpu == gpu).mean() > 0.99  # equal up to floating-point ties at p = 0.5


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is present")
def test_cuda_requested_without_cuda_is_one_clear_error():
    from lrgseg.grow.models import resolve_device

    with pytest.raises(LrgsegError, match="no CUDA device"):
        resolve_device("cuda")
    assert resolve_device("auto").type == "cpu"


@pytest.mark.parametrize("n", [1, 2, 3, 4, 255, 256, 257, 1000])
def test_centre_is_numpy_median(n):
    """The region median is np.median's to the bit, odd and even sizes, ties included."""
    from lrgseg.grow.engine import centre

    rng = np.random.default_rng(n)
    features = rng.normal(size=(2000, 11)).astype(np.float32)
    features[::7, 3] = 0.5  # ties
    members = np.sort(rng.choice(len(features), n, replace=False))
    got, want = centre(features, members), np.median(features[members], axis=0)
    assert got.dtype == want.dtype and np.array_equal(got, want)


def test_a_region_grows_the_same_whatever_was_grown_elsewhere():
    """Each region draws from its own random stream (seeded by its seed voxel), so a flat plate far
    away, whose regions interleave with the scene's in the seed order, changes none of the scene's
    labels: what makes a tile grow the untiled scan's regions (lrgseg.scale.stitch)."""
    from lrgseg.grow.models import load_model

    scene = boxes_on_floor()
    rng = np.random.default_rng(5)
    # beside the scene in x, so its voxels interleave with the scene's in the seed order (flat: curvature
    # 0, ties by voxel key); the minimum, and so the voxel grid, is kept
    plate = np.c_[rng.uniform(0, 2, 6000), rng.uniform(40, 42, 6000), np.zeros(6000)]
    checkpoint, device = load_model("default", "cpu")

    def labels(xyz):
        scan = prepare_scan(PointCloud.from_arrays(xyz), 0.05)
        policy = NetworkPolicy(checkpoint.model, device, scan.features)
        grown, _ = segment_scan(GrowContext(scan, reach=policy.reach), policy)
        return scan.grid.expand(grown)[: len(scene.xyz)]

    alone, beside = labels(scene.xyz), labels(np.r_[scene.xyz, plate])
    assert len(np.unique(alone)) > 2
    assert np.array_equal(renumber_by_first_point(alone), renumber_by_first_point(beside))


def test_regions_never_start_where_seeding_is_off():
    """A tile's rim (lrgseg.scale.executor) is grown into but seeds nothing."""
    scan = prepare_scan(boxes_on_floor(), 0.1)
    seedable = scan.points[:, 0] < 1.0
    ctx = GrowContext(scan, seedable=seedable)
    assert seedable[ctx.seeds()].all() and len(ctx.seeds()) == seedable.sum()
    _, regions = segment_scan(ctx, _policy(scan))
    assert regions and all(seedable[r.seed] for r in regions)


def test_progress_counts_the_points_taken_after_each_region():
    scan = prepare_scan(boxes_on_floor(), 0.1)
    ctx, counts = GrowContext(scan), []
    _, regions = segment_scan(ctx, _policy(scan), progress=counts.append)
    assert counts == np.cumsum([len(r.members) for r in regions]).tolist() and counts[-1] == ctx.visited.sum()
