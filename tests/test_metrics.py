"""Scores: agreement with scikit-learn, the protocol's matching and AP on hand-worked cases, files, speed."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import one_error_line, run
from sklearn.metrics import adjusted_mutual_info_score, adjusted_rand_score, normalized_mutual_info_score
from sklearn.metrics.cluster._expected_mutual_info_fast import expected_mutual_information
from test_engine import TINY

from lrgseg import io
from lrgseg.cloud import PointCloud
from lrgseg.core.voxel import voxel_thin
from lrgseg.errors import InputError
from lrgseg.evaluation import benchmark, report
from lrgseg.evaluation import scores as ev
from lrgseg.grow.network import LRGNet, save_checkpoint
from lrgseg.pipeline import Segmenter


def _sklearn(gt, pred):
    keep = gt != -1
    g, p = gt[keep], pred[keep]
    return (
        normalized_mutual_info_score(g, p, average_method="geometric"),
        adjusted_mutual_info_score(g, p, average_method="max"),
        adjusted_rand_score(g, p),
    )


@pytest.mark.parametrize("seed", range(40))
def test_info_scores_equal_sklearn(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 4000))
    gt = rng.integers(-1, int(rng.integers(1, 40)), n) * 7 + 10_000  # sparse, offset ids like mOSD's
    gt[rng.random(n) < 0.1] = -1
    pred = rng.integers(-1, int(rng.integers(1, 60)), n)
    if seed % 2:  # a prediction that mostly agrees, as a segmenter's would
        pred = np.where(rng.random(n) < 0.85, gt // 7, pred)
    if (gt != -1).sum() == 0:
        gt[0] = 3
    got = ev.scores(gt, pred)
    for key, want in zip(("nmi", "ami", "ari"), _sklearn(gt, pred)):
        assert np.isclose(got[key], want, rtol=0, atol=1e-12), (key, got[key], want)


@pytest.mark.parametrize(
    "gt, pred",
    [
        ([0, 0, 0], [5, 5, 5]),  # one cluster each: a perfect match by sklearn's convention
        ([0, 0, 1, 1], [3, 3, 3, 3]),  # one predicted cluster
        ([0, 1, 2, 3], [0, 1, 2, 3]),
        ([0, 0, 1, 1], [-1, -1, -1, 2]),  # -1 is just one more cluster for these scores
    ],
)
def test_info_scores_limit_cases_equal_sklearn(gt, pred):
    gt, pred = np.array(gt), np.array(pred)
    got = ev.scores(gt, pred)
    for key, want in zip(("nmi", "ami", "ari"), _sklearn(gt, pred)):
        assert np.isclose(got[key], want, rtol=0, atol=1e-12), (key, got[key], want)


def test_windowed_expected_mi_equals_full_sum(monkeypatch):
    rng = np.random.default_rng(7)
    for _ in range(10):
        n = int(rng.integers(1000, 30000))
        gt = rng.choice(30, n, p=rng.dirichlet(np.full(30, 0.3)))
        pred = rng.choice(50, n, p=rng.dirichlet(np.full(50, 2.0)))
        c = ev.contingency(gt, pred)
        windowed = ev._expected_mi(c.gt_sizes, c.pred_sizes, c.n)
        with monkeypatch.context() as m:
            m.setattr(ev, "_WINDOW_PAD", float(n))  # every possible n_ij
            full = ev._expected_mi(c.gt_sizes, c.pred_sizes, c.n)
        assert abs(windowed - full) < 1e-15
        assert np.isclose(windowed, expected_mutual_information(c.matrix, c.n), rtol=1e-10, atol=1e-15)


def test_matching_hand_worked():
    # GT: A = points 0-5 (6), B = 6-9 (4), C = 10-11 (2).
    gt = np.array([0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2])
    # p0 = A's first 5 points + B's first point      -> IoU(A, p0) = 5 / (6 + 6 - 5) = 5/7 > 0.5: match
    # p1 = A's last point + B's other 3 points       -> IoU(B, p1) = 3 / (4 + 4 - 3) = 3/5 > 0.5: match
    # p2, p3 = one point of C each                   -> IoU(C, p2) = 1 / (2 + 1 - 1) = 1/2, not > 0.5
    pred = np.array([0, 0, 0, 0, 0, 1, 0, 1, 1, 1, 2, 3])
    s = ev.scores(gt, pred)
    assert s["prc"] == pytest.approx(2 / 4)  # 2 of 4 predictions matched
    assert s["rcl"] == pytest.approx(2 / 3)  # 2 of 3 ground-truth instances matched
    assert s["miou"] == pytest.approx((5 / 7 + 3 / 5 + 1 / 2) / 3)


def test_miou_skips_predictions_matched_to_larger_instances():
    # GT: A = 0-3 (4 points, visited first), B = 4-5 (2 points); a ground-truth -1 point is ignored.
    gt = np.array([0, 0, 0, 0, 1, 1, -1])
    # p0 = A + B's first point (+ the ignored point): IoU(A, p0) = 4 / (4 + 5 - 4) = 4/5, a match.
    # B's other point has no instance (-1).  IoU(B, p0) = 1 / (2 + 5 - 1) = 1/6, but p0 is taken by A,
    # so B's best IoU with a still-unmatched prediction is 0:  mIoU = (4/5 + 0) / 2 = 0.4, not (4/5 + 1/6) / 2.
    pred = np.array([0, 0, 0, 0, 0, -1, 0])
    s = ev.scores(gt, pred)
    assert s["miou"] == pytest.approx(0.4)
    assert s["prc"] == pytest.approx(1.0)  # the one real prediction is matched; -1 is not a prediction
    assert s["rcl"] == pytest.approx(0.5)
    assert (s["points"], s["gt_instances"], s["pred_instances"]) == (6, 2, 1)


def _ap_case():
    # GT: A = 0-3 (4 points), B = 4-5 (2), D = 6-13 (8).
    gt = np.array([0] * 4 + [1] * 2 + [2] * 8)
    # q0 = D's points 6-9 (size 4): IoU(D) = 4/8 = 0.5
    # q1 = A's points 0-2 (size 3): IoU(A) = 3/4 = 0.75
    # q2 = B exactly      (size 2): IoU(B) = 1
    # A's point 3 and D's points 10-13 have no instance.
    pred = np.array([1, 1, 1, -1, 2, 2, 0, 0, 0, 0, -1, -1, -1, -1])
    return gt, pred


def test_ap_hand_worked_with_size_confidence():
    gt, pred = _ap_case()
    s = ev.scores(gt, pred)
    # Confidence = size: q0 (4), q1 (3), q2 (2).
    # t = 0.50..0.70 (5 thresholds): q0 FP (0.5 is not > 0.5), q1 TP, q2 TP
    #   precision 0, 1/2, 2/3; recall 0, 1/3, 2/3; envelope 2/3 everywhere -> AP = 1/3 * 2/3 + 1/3 * 2/3 = 4/9
    # t = 0.75..0.95 (5 thresholds): only q2 passes -> precision 0, 0, 1/3; recall 0, 0, 1/3 -> AP = 1/9
    assert s["ap50"] == pytest.approx(4 / 9)
    assert s["ap"] == pytest.approx((5 * 4 / 9 + 5 * 1 / 9) / 10)
    # t = 0.25: q0 -> D, q1 -> A, q2 -> B, all TP: precision 1, recall 1/3, 2/3, 1 -> AP = 1
    assert s["ap25"] == pytest.approx(1.0)
    # The protocol's matching on the same case: q1-A and q2-B; mIoU over D, A, B = (0.5 + 0.75 + 1) / 3.
    assert (s["prc"], s["rcl"]) == (pytest.approx(2 / 3), pytest.approx(2 / 3))
    assert s["miou"] == pytest.approx(0.75)


def test_ap_with_given_confidence():
    gt, pred = _ap_case()
    # Order q1 (0.9), q2 (0.8), q0 (0.1): at 0.5 TP, TP, FP -> precision 1, 1, 2/3; recall 1/3, 2/3, 2/3
    #   -> AP50 = 1/3 * 1 + 1/3 * 1 = 2/3.  An array indexed by label works the same as a dict.
    for confidence in ({0: 0.1, 1: 0.9, 2: 0.8}, np.array([0.1, 0.9, 0.8])):
        assert ev.scores(gt, pred, confidence=confidence)["ap50"] == pytest.approx(2 / 3)
    with pytest.raises(InputError, match="confidence"):
        ev.scores(gt, pred, confidence={0: 1.0})


def test_ap25_greedy_takes_best_free_instance():
    # GT: A = 0-3, B = 4-7.
    gt = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    pred = np.array([0, 0, 0, 1, 0, 0, 1, 1])
    # p0 = {0, 1, 2, 4, 5} (most confident): IoU(A) = 3 / (4 + 5 - 3) = 1/2, IoU(B) = 2 / (4 + 5 - 2) = 2/7;
    #   both pass 0.25 and it takes the better one, A.
    # p1 = {3, 6, 7}: IoU(A) = 1/6, IoU(B) = 2 / (4 + 3 - 2) = 0.4 > 0.25 and B is free: TP.
    # (Had p0 taken B, p1 would be a false positive and AP25 = 1/2.)
    s = ev.scores(gt, pred, confidence={0: 1.0, 1: 0.5})
    # t = 0.25: TP, TP -> AP25 = 1.  t = 0.5: neither passes (1/2 is not > 0.5, 0.4) -> AP50 = 0.
    assert s["ap25"] == pytest.approx(1.0)
    assert s["ap50"] == 0.0


def test_evaluate_scan_uses_first_point_per_voxel():
    # Points 0 and 1 share a 1 cm voxel (point 0 is kept); point 2 is alone.
    xyz = np.array([[0.0, 0.0, 0.0], [0.004, 0.0, 0.0], [0.05, 0.0, 0.0]]) + [500000.0, 5e6, 10.0]
    gt = np.array([0, 0, 1])
    pred = np.array([0, 1, 1])
    s = ev.evaluate_scan(xyz, gt, pred, 0.01)
    assert s["points"] == 2 and s["all_points"] == 3
    assert s["nmi"] == 1.0 and s["ari"] == 1.0 and s["miou"] == 1.0  # kept points: gt [0, 1], pred [0, 1]
    assert s["all_ari"] < 1.0
    assert s["all_miou"] == pytest.approx((1 / 2 + 1 / 2) / 2)  # A vs p0: 1/2; B vs p1: 1/2


def test_evaluate_with_a_voxel_size_needs_positions_and_a_positive_size():
    gt = pred = np.array([0, 0, 1])
    with pytest.raises(InputError, match="voxel_size needs the points' xyz"):
        ev.evaluate(gt, pred, voxel_size=0.01)  # it scored every label as if no voxel size were given
    with pytest.raises(InputError, match="voxel_size -1: must be a positive"):
        ev.evaluate(gt, pred, xyz=np.zeros((3, 3)), voxel_size=-1)
    assert ev.evaluate(gt, pred, xyz=np.eye(3), voxel_size=0.01)["points"] == 3


def test_mean_row_weights_scans_equally():
    rows = [{"scan": "a", "nmi": 1.0, "points": 10}, {"scan": "b", "nmi": 0.5, "points": 1000}]
    assert ev.mean_row(rows) == {"scan": "mean", "nmi": 0.75, "points": 505.0}


def _write_ply(path: Path, xyz, **fields):
    from lrgseg import io

    io.write(PointCloud.from_arrays(xyz, **fields), path)
    return path


def test_empty_ground_truth_is_not_scored_nor_averaged(tmp_path, capsys):
    """Ground truth all -1 used to score NMI/AMI/ARI 1.000 and count in the mean (issue 21)."""
    rng = np.random.default_rng(1)
    xyz = rng.random((300, 3))
    split = (xyz[:, 0] > 0.5).astype(np.int32)
    _write_ply(tmp_path / "a.ply", xyz, gt=split, instance=split)
    _write_ply(tmp_path / "b.ply", xyz, gt=np.full(300, -1, np.int32), instance=split)
    code, out, err = run(
        capsys, "evaluate", tmp_path, "--gt-field", "gt", "--voxel-size", "0.05", "--json", tmp_path / "r.json"
    )
    assert code == 0 and "b: no ground truth (every point is -1): not scored, left out of the mean" in err
    a, b, mean = json.loads((tmp_path / "r.json").read_text())
    assert b["note"] == "no ground truth" and all(b[k] is None for k in ("nmi", "ami", "ari", "all_nmi", "miou"))
    assert mean["note"] == "1 scan(s) without ground truth left out"
    assert mean["nmi"] == a["nmi"] == 1.0 and mean["points"] == a["points"]


def test_evaluate_files_folders_and_outputs(tmp_path):
    rng = np.random.default_rng(0)
    gt_dir, pred_dir = tmp_path / "gt", tmp_path / "pred"
    gt_dir.mkdir()
    pred_dir.mkdir()
    for k in range(2):
        xyz = rng.random((300, 3))
        gt = (xyz[:, 0] > 0.5).astype(np.int32)
        _write_ply(gt_dir / f"scan{k}.ply", xyz, instance=gt)
        pred = gt if k == 0 else np.zeros_like(gt)
        _write_ply(pred_dir / f"scan{k}.lrgseg.ply", xyz, instance=pred.astype(np.int32))
    pairs = report.pair_files(gt_dir, pred_dir)
    assert [(g.name, p.name) for g, p in pairs] == [
        ("scan0.ply", "scan0.lrgseg.ply"),
        ("scan1.ply", "scan1.lrgseg.ply"),
    ]
    rows = report.evaluate_files(pairs, voxel_size=0.05)
    assert [r["scan"] for r in rows] == ["scan0", "scan1", "mean"]
    assert rows[0]["nmi"] == 1.0 and rows[1]["nmi"] == 0.0 and rows[2]["nmi"] == 0.5
    report.write_json(rows, tmp_path / "s.json")
    report.write_csv(rows, tmp_path / "s.csv")
    assert json.loads((tmp_path / "s.json").read_text())[2]["scan"] == "mean"
    assert (tmp_path / "s.csv").read_text().splitlines()[0].startswith("scan,voxel_size,nmi")
    # A file alone must hold both fields; a missing field names the file.
    with pytest.raises(InputError, match=r"scan0\.ply: no field 'cluster'"):
        report.evaluate_files(report.pair_files(gt_dir / "scan0.ply"), pred_field="cluster", voxel_size=0.05)
    other = tmp_path / "other"
    other.mkdir()
    _write_ply(other / "unrelated.ply", rng.random((10, 3)), instance=np.zeros(10, np.int32))
    with pytest.raises(InputError, match="no prediction for scan0.ply"):
        report.pair_files(gt_dir, other)


def test_one_million_points_timing(capsys):
    rng = np.random.default_rng(0)
    n = 1_000_000
    xyz = rng.random((n, 3)) * [20, 20, 3]
    gt = (xyz[:, 0] // 2).astype(int) * 10 + (xyz[:, 1] // 2).astype(int) + 100 * (xyz[:, 2] > 1.5)  # 200
    pred = gt + 1000 * ((xyz[:, 0] % 2) < 0.5)  # every instance split in two
    noisy = rng.random(n) < 0.03
    pred[noisy] = rng.integers(0, 400, noisy.sum())
    pred[rng.random(n) < 0.01] = -1
    start = time.perf_counter()
    s = ev.evaluate_scan(xyz, gt, pred, 0.05)
    seconds = time.perf_counter() - start
    with capsys.disabled():
        print(
            f"\nevaluate_scan on {n:,} points ({s['points']:,} voxels, {s['gt_instances']} GT, "
            f"{s['pred_instances']} predicted instances): {seconds:.3f} s"
        )
    assert 0 < s["all_nmi"] < 1


def _labelled_files(folder: Path, n: int = 2) -> list[Path]:
    """Two separated planes per scan, ground truth in ``instance``, a half-right prediction in ``pred``."""
    folder.mkdir()
    rng = np.random.default_rng(1)
    paths = []
    for k in range(n):
        grid = np.stack(np.meshgrid(np.arange(20), np.arange(20), indexing="ij"), -1).reshape(-1, 2) * 0.02
        xyz = np.concatenate([np.c_[grid, np.zeros(400)], np.c_[grid + [1.0, 0], np.zeros(400)]])
        xyz += rng.normal(0, 1e-4, xyz.shape)
        gt = np.repeat([0, 1], 400).astype(np.int32)
        pred = gt if k == 0 else np.zeros_like(gt)
        paths.append(_write_ply(folder / f"scan{k}.ply", xyz, instance=gt, pred=pred))
    return paths


def test_cli_evaluate_folder_with_reports_and_previews(tmp_path, capsys):
    _labelled_files(tmp_path / "scans")
    code, out, err = run(
        capsys,
        "evaluate",
        tmp_path / "scans",
        "--pred-field",
        "pred",
        "--voxel-size",
        "0.02",
        "--json",
        tmp_path / "r.json",
        "--csv",
        tmp_path / "r.csv",
        "--preview",
        tmp_path / "png",
    )
    assert code == 0, err
    assert "scan0" in out and "mean" in out and "NMI" in out
    rows = json.loads((tmp_path / "r.json").read_text())
    assert [r["scan"] for r in rows] == ["scan0", "scan1", "mean"]
    assert rows[0]["nmi"] == 1.0 and rows[1]["nmi"] == 0.0 and rows[2]["ari"] == pytest.approx(0.5)
    assert len((tmp_path / "r.csv").read_text().splitlines()) == 4
    assert sorted(p.name for p in (tmp_path / "png").iterdir()) == ["scan0.png", "scan1.png"]


def test_cli_evaluate_two_files_and_errors(tmp_path, capsys):
    a, b = _labelled_files(tmp_path / "scans")
    code, _out, _ = run(
        capsys,
        "evaluate",
        a,
        b,
        "--pred-field",
        "pred",
        "--voxel-size",
        "0.02",
        "--preview",
        tmp_path / "one.png",
    )
    assert code == 0 and (tmp_path / "one.png").read_bytes()[:4] == b"\x89PNG"
    code, _, err = run(capsys, "evaluate", a)
    assert code == 2 and "both be field 'instance'" in one_error_line(err)
    code, _, err = run(capsys, "evaluate", a, "--pred-field", "nope")
    assert code == 2 and "scan0.ply: no field 'nope'" in one_error_line(err)
    code, _, err = run(capsys, "evaluate", a, "--pred-field", "pred", "--json", tmp_path / "no" / "r.json")
    assert code == 2 and "does not exist" in one_error_line(err)


def test_cli_evaluate_reads_the_field_a_segmented_copy_records(tmp_path, capsys):
    """``segment --field pred`` of a labelled scan keeps its ``instance`` (the ground truth): scoring
    the copy's ``instance`` against the truth would be a perfect score of nothing."""
    (a,) = _labelled_files(tmp_path / "scans", n=1)
    code, _, err = run(capsys, "segment", a, "-o", tmp_path / "seg.ply", "--field", "pred2", "--method", "normal", "-q")
    assert code == 0, err
    code, out, err = run(
        capsys, "evaluate", a, tmp_path / "seg.ply", "--voxel-size", "0.02", "--json", tmp_path / "r.json"
    )
    (row, _mean) = json.loads((tmp_path / "r.json").read_text())
    assert code == 0 and row["pred_field"] == "pred2" and "instance vs pred2" in out
    code, _, err = run(capsys, "evaluate", tmp_path / "seg.ply", "--voxel-size", "0.02")  # one file: the record's field
    assert code == 0, err
    code, _, err = run(capsys, "evaluate", a, tmp_path / "seg.ply", "--pred-field", "instance", "--voxel-size", "0.02")
    assert code == 0  # named: as asked


def test_benchmark_harness_and_cli(tmp_path, capsys):
    paths = _labelled_files(tmp_path / "scans")
    rows = benchmark.benchmark(tmp_path / "scans", benchmark.segmenters_for(["dbscan", "smoothness"], voxel_size=0.02))
    summary = benchmark.summary_rows(rows)
    assert [r["method"] for r in summary] == ["dbscan", "smoothness"] and summary[0]["model"] is None
    assert [r["scan"] for r in rows if r["method"] == "dbscan"] == ["scan0", "scan1", "mean"]
    assert summary[0]["nmi"] == 1.0  # two separated planes: dbscan finds both in both scans
    assert summary[0]["seconds"] > 0 and summary[0]["peak_mib"] > 10 and summary[0]["extra_mib"] >= 0
    whole = {"whole": OneInstance(method="dbscan", voxel_size=0.02)}
    custom = benchmark.benchmark(paths[:1], whole, isolate=False)
    assert custom[-1]["nmi"] == 0.0 and np.isnan(custom[-1]["peak_mib"])
    network = tmp_path / "tiny.pt"
    save_checkpoint(LRGNet(TINY), network)
    learned = benchmark.benchmark(
        paths[:1], benchmark.segmenters_for(["lrgnet"], voxel_size=0.02, model=network, device="cpu"), isolate=False
    )
    assert [r["model"] for r in learned] == [str(network)] * 2  # which network ran is on every row
    # A protocol voxel of its own: growing on 2 cm voxels, scoring on one point per 5 cm voxel.
    coarse = benchmark.benchmark(paths[:1], whole, isolate=False, score_voxel_size=0.05)[0]
    xyz = io.read(paths[0]).local_xyz()
    assert coarse["voxel_size"] == 0.02 and coarse["score_voxel_size"] == 0.05
    assert (
        coarse["points"] == len(voxel_thin(xyz - np.floor(xyz.min(0) / 0.05) * 0.05, 0.05).kept) < custom[0]["points"]
    )
    code, out, err = run(
        capsys,
        "bench",
        tmp_path / "scans",
        "--methods",
        "dbscan",
        "--voxel-size",
        "0.02",
        "--json",
        tmp_path / "b.json",
        "-q",
    )
    assert code == 0, err
    assert "dbscan" in out and "s/scan" in out
    assert len(json.loads((tmp_path / "b.json").read_text())) == 3
    code, _, err = run(capsys, "bench", tmp_path / "scans", "--methods", "watershed")
    assert code == 2 and "--methods 'watershed': unknown" in one_error_line(err)
    code, _, err = run(capsys, "bench", tmp_path / "scans", "--methods", "dbscan", "--score-voxel-size", "0")
    assert code == 2 and "--score-voxel-size 0: must be a positive number" in one_error_line(err)


class OneInstance(Segmenter):
    """A stand-in segmenter for the harness: everything is one instance."""

    def segment(self, cloud, *args, **kwargs):
        return np.zeros(len(cloud), np.int32)
