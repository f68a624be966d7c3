"""Instance-segmentation scores with the paper's protocol, all from one contingency matrix.

Why one contingency matrix: every score here (NMI, AMI, ARI, the IoU matching behind PRC/RCL/mIoU and
AP) depends on the labels only through the counts ``n_ij`` of points with ground-truth instance ``i``
and predicted instance ``j``.  Counting those once (one ``bincount`` over label pairs) takes tens of
milliseconds for a million points, where the reference rescans every point for every pair of
instances; the rest of the work is per instance pair, not per point.

Label conventions:

* ground truth ``-1`` marks points to ignore: they are dropped before anything is counted;
* prediction ``-1`` means "no instance": it is one extra cluster for NMI/AMI/ARI (as the reference
  counts its unlabelled points) and takes no part in matching, PRC or AP.

Protocol (the paper's; ``docs/design.md``): NMI with the geometric normaliser, AMI with the max normaliser,
ARI; ground-truth instances visited in descending size, a still-unmatched prediction with
IoU > 0.5 is a match; PRC = matched predictions / predictions, RCL = matched ground truth / ground
truth, mIoU = mean over ground truth of the best IoU with a still-unmatched prediction.  Per scan on
one point per voxel (the first point of each voxel, keys ``round(xyz / size)``), and on all points
(keys prefixed ``all_``); the mean over scans weights every scan equally.

AP is added for comparison with instance-segmentation benchmarks (class-agnostic, ScanNet style):
predictions sorted by confidence, each matched greedily to the unmatched ground-truth instance of
highest IoU above the threshold (strictly, as the protocol's ``> 0.5``), AP = area under the
all-point interpolated precision-recall curve; ``ap`` averages the thresholds 0.50:0.95:0.05,
``ap50`` and ``ap25`` are single thresholds.  Region growing gives no per-instance confidence, so by
default an instance's confidence is its size (number of evaluated points): big segments are the
surest.  Pass ``confidence`` (a mapping or array indexed by predicted label) to use real scores.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.special import gammaln

from lrgseg.cloud import as_labels
from lrgseg.core.voxel import voxel_thin
from lrgseg.errors import InputError

#: Score keys in display order (the ``all_`` variants follow the same order).
METRICS = ("nmi", "ami", "ari", "prc", "rcl", "miou", "ap", "ap50", "ap25")
AP_THRESHOLDS = tuple(np.round(np.arange(0.5, 0.951, 0.05), 2))
_EPS = np.finfo(np.float64).eps
# Each pair's hypergeometric sum in _expected_mi spans mean +- (_WINDOW_SIGMAS sigma + _WINDOW_PAD).
_WINDOW_SIGMAS, _WINDOW_PAD = 8.0, 12.0
_BLOCK_PAIRS = 4096  # pairs per block of _expected_mi (about 150k terms)


@dataclass
class Contingency:
    """Counts of points per (ground-truth instance, predicted label) pair, sparse.

    Rows follow ``gt_ids``, columns ``pred_ids`` (both sorted; ``-1`` "no instance" is a column).
    """

    matrix: sparse.csr_matrix  #: (R, C) int64
    gt_ids: np.ndarray
    pred_ids: np.ndarray

    @property
    def n(self) -> int:
        return int(self.matrix.sum())

    @property
    def gt_sizes(self) -> np.ndarray:
        return np.asarray(self.matrix.sum(axis=1)).ravel()

    @property
    def pred_sizes(self) -> np.ndarray:
        return np.asarray(self.matrix.sum(axis=0)).ravel()


def _compact(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sorted distinct ids, index of every label among them): a lookup table when the id range is
    small (O(N), no sort), ``np.unique`` otherwise."""
    if labels.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    lo, hi = int(labels.min()), int(labels.max())
    if hi - lo < max(4 * labels.size, 1 << 16):
        present = np.zeros(hi - lo + 1, bool)
        present[labels - lo] = True
        ids = np.flatnonzero(present) + lo
        table = np.cumsum(present) - 1
        return ids, table[labels - lo]
    ids, inverse = np.unique(labels, return_inverse=True)
    return ids, inverse.ravel()


def contingency(gt: np.ndarray, pred: np.ndarray) -> Contingency:
    """One sparse contingency matrix from label pairs; ground-truth ``-1`` points are dropped."""
    gt = as_labels(gt, "ground-truth")
    pred = as_labels(pred, "predicted")
    if gt.shape != pred.shape:
        raise InputError(f"ground truth has {gt.size} labels but the prediction has {pred.size}")
    keep = gt != -1
    if not keep.all():
        gt, pred = gt[keep], pred[keep]
    gt_ids, gi = _compact(gt)
    pred_ids, pj = _compact(pred)
    shape = (len(gt_ids), len(pred_ids))
    key = gi * shape[1] + pj
    if shape[0] * shape[1] <= 1 << 24:
        counts = np.bincount(key, minlength=shape[0] * shape[1])
        cells = np.flatnonzero(counts)
        counts = counts[cells]
    else:
        cells, counts = np.unique(key, return_counts=True)
    rows, cols = np.divmod(cells, max(shape[1], 1))
    matrix = sparse.csr_matrix((counts.astype(np.int64), (rows, cols)), shape=shape)
    return Contingency(matrix=matrix, gt_ids=gt_ids, pred_ids=pred_ids)


# ---------------------------------------------------------------------------------------------
# Information-theoretic and pair-counting scores (identical to scikit-learn's definitions)


def _entropy(sizes: np.ndarray) -> float:
    sizes = sizes[sizes > 0].astype(np.float64)
    if sizes.size <= 1:
        return 0.0
    total = sizes.sum()
    return float(-np.sum((sizes / total) * (np.log(sizes) - math.log(total))))


def _mutual_info(c: Contingency) -> float:
    rows, cols, nij = sparse.find(c.matrix)
    a, b = c.gt_sizes, c.pred_sizes
    if a.size <= 1 or b.size <= 1:
        return 0.0
    n = float(nij.sum())
    p = nij / n
    outer = a[rows].astype(np.int64) * b[cols].astype(np.int64)
    mi = p * (np.log(nij) - math.log(n)) + p * (-np.log(outer) + 2 * math.log(n))
    mi = np.where(np.abs(mi) < _EPS, 0.0, mi)
    return float(max(mi.sum(), 0.0))


def _expected_mi(a: np.ndarray, b: np.ndarray, n: int) -> float:
    """Expected mutual information of two random labellings with cluster sizes ``a`` and ``b``.

    The exact sum (scikit-learn's ``expected_mutual_information``) runs over every possible
    ``n_ij`` of every pair, ``sum_ij min(a_i, b_j)`` terms: seconds for a million points.  Here each
    pair's hypergeometric distribution is summed only within ``mean +- (8 sigma + 12)``, outside
    which the terms are negligible (the tests compare with the full sum: equal to 1e-15), and
    ``log k!`` comes from one table, so a term costs a few look-ups.  Blocks of ground-truth rows
    keep the temporaries small.
    """
    if a.size <= 1 or b.size <= 1:
        return 0.0
    a, b = a.astype(np.int64), b.astype(np.int64)
    log_fact = gammaln(np.arange(n + 1, dtype=np.float64) + 1)  # log k! for k = 0..n
    row_const = log_fact[a] + log_fact[n - a]
    col_const = log_fact[b] + log_fact[n - b] - log_fact[n]
    log_n = math.log(n)
    emi = 0.0
    step = max(1, _BLOCK_PAIRS // b.size)
    for start in range(0, a.size, step):
        ai = np.repeat(a[start : start + step], b.size)
        bj = np.tile(b, len(ai) // b.size)
        af, bf = ai.astype(np.float64), bj.astype(np.float64)
        mean = af * bf / n
        sigma = np.sqrt(af * bf * (n - af) * (n - bf) / (float(n) ** 2 * max(n - 1, 1)))
        lo = np.maximum(np.maximum(1, ai + bj - n), np.floor(mean - _WINDOW_SIGMAS * sigma - _WINDOW_PAD))
        hi = np.minimum(np.minimum(ai, bj), np.ceil(mean + _WINDOW_SIGMAS * sigma + _WINDOW_PAD))
        width = np.maximum(hi - lo + 1, 0).astype(np.int64)
        const = (row_const[start : start + step, None] + col_const[None, :]).ravel()
        # One entry per term: n_ij runs from lo to hi within each pair.
        nij = np.repeat(lo.astype(np.int64) - np.cumsum(width) + width, width) + np.arange(width.sum())
        a_t, b_t = np.repeat(ai, width), np.repeat(bj, width)
        log_pmf = (
            np.repeat(const, width)
            - log_fact[nij]
            - log_fact[a_t - nij]
            - log_fact[b_t - nij]
            - log_fact[n - a_t - b_t + nij]
        )
        log_ratio = np.log(nij) - np.repeat(np.log(af) + np.log(bf) - log_n, width)  # log(N n_ij / (a_i b_j))
        emi += float(np.sum(nij / n * log_ratio * np.exp(log_pmf)))
    return emi


def _clamp(x: float) -> float:
    """Keep the sign but stay at least one epsilon from zero (scikit-learn's AMI guard)."""
    return min(x, -_EPS) if x < 0 else max(x, _EPS)


def info_scores(c: Contingency) -> dict[str, float]:
    """NMI (geometric normaliser), AMI (max normaliser) and ARI, as scikit-learn defines them."""
    a, b = c.gt_sizes, c.pred_sizes
    n = int(a.sum())
    r, k = a.size, b.size
    h_gt, h_pred = _entropy(a), _entropy(b)
    mi = _mutual_info(c)
    if r == k == 1 or r == k == 0:
        nmi = ami = 1.0
    else:
        nmi = 0.0 if mi == 0 else mi / math.sqrt(h_gt * h_pred)
        if r == 1 or k == 1:
            ami = 0.0
        else:
            emi = _expected_mi(a, b, n)
            ami = _clamp(mi - emi) / _clamp(max(h_gt, h_pred) - emi)
    # Pair counts as Python integers: squares of a million points overflow nothing this way.
    sum_sq = int(np.sum(c.matrix.data.astype(np.int64) ** 2))
    sum_a = int(np.sum(a.astype(np.int64) ** 2))
    sum_b = int(np.sum(b.astype(np.int64) ** 2))
    tp = sum_sq - n
    fp = sum_a - sum_sq  # same ground truth, different prediction
    fn = sum_b - sum_sq
    tn = n * n - fp - fn - sum_sq
    ari = 1.0 if fn == 0 and fp == 0 else 2.0 * (tp * tn - fn * fp) / ((tp + fn) * (fn + tn) + (tp + fp) * (fp + tn))
    return {"nmi": float(nmi), "ami": float(ami), "ari": float(ari)}


# ---------------------------------------------------------------------------------------------
# IoU matching: PRC, RCL, mIoU and AP


def instance_ious(c: Contingency) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nonzero (gt row, prediction column, IoU) entries over real predictions (``-1`` column left
    out), plus the ground-truth and prediction sizes."""
    coo = c.matrix.tocoo()
    g, p = c.gt_sizes, c.pred_sizes
    real = c.pred_ids[coo.col] != -1
    rows, cols, inter = coo.row[real], coo.col[real], coo.data[real].astype(np.float64)
    iou = inter / (g[rows] + p[cols] - inter)
    return rows, cols, iou, g, p


def match_scores(c: Contingency) -> dict[str, float]:
    """PRC, RCL and mIoU with the protocol's greedy descending-size matching, vectorised.

    An IoU above 0.5 pairs a prediction with at most one ground-truth instance and vice versa (each
    would need more than half of the other), so the matches do not depend on the visiting order.
    Only mIoU does: a prediction matched to a larger instance is no longer available to smaller
    ones, so an entry (i, j) counts for instance i unless j was matched to an instance visited
    before i.
    """
    rows, cols, iou, g, _ = instance_ious(c)
    n_gt = len(g)
    n_pred = int(np.count_nonzero(c.pred_ids != -1))
    if n_gt == 0:
        return {"prc": float("nan") if n_pred == 0 else 0.0, "rcl": float("nan"), "miou": float("nan")}
    rank = np.empty(n_gt, np.int64)
    rank[np.argsort(-g, kind="stable")] = np.arange(n_gt)  # descending size, ties in id order
    is_match = iou > 0.5
    matched_rank = np.full(len(c.pred_ids), np.iinfo(np.int64).max)
    matched_rank[cols[is_match]] = rank[rows[is_match]]
    available = matched_rank[cols] >= rank[rows]
    best = np.zeros(n_gt)
    np.maximum.at(best, rows[available], iou[available])
    matches = int(is_match.sum())
    return {"prc": matches / n_pred if n_pred else 0.0, "rcl": matches / n_gt, "miou": float(best.mean())}


def _average_precision(tp: np.ndarray, n_gt: int) -> float:
    """All-point interpolated area under precision-recall, ``tp`` in descending-confidence order."""
    if tp.size == 0:
        return 0.0
    ctp = np.cumsum(tp)
    precision = ctp / np.arange(1, tp.size + 1)
    recall = ctp / n_gt
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    steps = np.diff(np.concatenate([[0.0], recall]))
    return float(np.sum(steps * envelope))


def ap_scores(c: Contingency, confidence: Mapping[int, float] | np.ndarray | None = None) -> dict[str, float]:
    """Class-agnostic AP (mean over IoU 0.50:0.95), AP50 and AP25; see the module docstring."""
    rows, cols, iou, g, p = instance_ious(c)
    n_gt = len(g)
    real = np.flatnonzero(c.pred_ids != -1)
    if n_gt == 0:
        return {"ap": float("nan"), "ap50": float("nan"), "ap25": float("nan")}
    if confidence is None:
        conf = p[real].astype(np.float64)
    else:
        try:
            conf = np.array([float(confidence[int(label)]) for label in c.pred_ids[real]])
        except (KeyError, IndexError) as exc:
            raise InputError(f"no confidence given for predicted instance {exc.args[0]}") from None
    order = real[np.argsort(-conf, kind="stable")]  # columns, most confident first
    best_iou = np.zeros(len(c.pred_ids))
    np.maximum.at(best_iou, cols, iou)
    by_pred = sparse.csc_matrix((iou, (rows, cols)), shape=(n_gt, len(c.pred_ids)))

    def ap_at(t: float) -> float:
        if t >= 0.5:
            # Above 0.5 candidates are unique both ways: a prediction is a true positive iff its best IoU passes.
            tp = best_iou[order] > t
        else:
            tp = np.zeros(order.size, bool)
            taken = np.zeros(n_gt, bool)
            for k in np.flatnonzero(best_iou[order] > t):
                col = order[k]
                start, end = by_pred.indptr[col], by_pred.indptr[col + 1]
                cand_rows, cand_iou = by_pred.indices[start:end], by_pred.data[start:end]
                ok = (cand_iou > t) & ~taken[cand_rows]
                if ok.any():
                    taken[cand_rows[ok][np.argmax(cand_iou[ok])]] = True
                    tp[k] = True
        return _average_precision(tp, n_gt)

    return {"ap": float(np.mean([ap_at(t) for t in AP_THRESHOLDS])), "ap50": ap_at(0.5), "ap25": ap_at(0.25)}


def scores(
    gt: np.ndarray, pred: np.ndarray, *, confidence: Mapping[int, float] | np.ndarray | None = None
) -> dict[str, float]:
    """Every score of one labelling against the ground truth (see the module docstring)."""
    c = contingency(gt, pred)
    out: dict[str, float] = {}
    # without ground truth every labelling would "agree" (NMI 1): there is nothing to score
    out.update(info_scores(c) if len(c.gt_ids) else dict.fromkeys(("nmi", "ami", "ari"), float("nan")))
    out.update(match_scores(c))
    out.update(ap_scores(c, confidence))
    out["points"] = c.n
    out["gt_instances"] = len(c.gt_ids)
    out["pred_instances"] = int(np.count_nonzero(c.pred_ids != -1))
    return out


def evaluate_scan(
    xyz: np.ndarray,
    gt: np.ndarray,
    pred: np.ndarray,
    voxel_size: float,
    *,
    confidence: Mapping[int, float] | np.ndarray | None = None,
) -> dict[str, float]:
    """Scores on one point per voxel (the protocol's) and, prefixed ``all_``, on every point.

    The voxel partition is that of ``round(xyz / voxel_size)``; coordinates are shifted by a whole
    number of voxels first so that far-from-origin data stays within the key range.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    gt, pred = np.asarray(gt).ravel(), np.asarray(pred).ravel()
    if not (len(xyz) == len(gt) == len(pred)):
        raise InputError(f"{len(xyz)} points but {len(gt)} ground-truth and {len(pred)} predicted labels")
    finite = np.isfinite(xyz).all(axis=1)
    if not finite.all():  # non-finite points have no voxel; they still count among all points
        xyz_v, gt_v, pred_v = xyz[finite], gt[finite], pred[finite]
    else:
        xyz_v, gt_v, pred_v = xyz, gt, pred
    shift = np.floor(xyz_v.min(axis=0) / voxel_size) * voxel_size if len(xyz_v) else np.zeros(3)
    kept = voxel_thin(xyz_v - shift, voxel_size).kept
    out = {"voxel_size": float(voxel_size)}
    out.update(scores(gt_v[kept], pred_v[kept], confidence=confidence))
    out.update({f"all_{k}": v for k, v in scores(gt, pred, confidence=confidence).items()})
    return out


def mean_row(rows: Sequence[Mapping[str, object]], name: str = "mean") -> dict[str, object]:
    """Mean of every numeric column over scans, each scan weighted equally (NaNs skipped)."""
    out: dict[str, object] = {"scan": name}
    keys = [k for k, v in rows[0].items() if isinstance(v, (int, float)) and not isinstance(v, bool)] if rows else []
    for key in keys:
        values = np.array([float(r[key]) for r in rows if isinstance(r.get(key), (int, float))])
        finite = values[np.isfinite(values)]
        out[key] = float(finite.mean()) if finite.size else float("nan")
    return out


def evaluate(
    gt: np.ndarray, pred: np.ndarray, *, xyz: np.ndarray | None = None, voxel_size: float | None = None
) -> dict[str, float]:
    """The paper's scores (NMI, AMI, ARI, PRC, RCL, mIoU) and class-agnostic AP/AP50/AP25.

    With ``xyz`` and ``voxel_size`` the protocol's figures are computed on one point per voxel and
    the all-point figures are added with an ``all_`` prefix; otherwise on the labels as given.
    """
    if voxel_size is not None:
        if xyz is None:  # a voxel needs the points' positions: scoring every label would mislead
            raise InputError("voxel_size needs the points' xyz to score one point per voxel", param="voxel_size")
        if not (np.isfinite(voxel_size) and voxel_size > 0):
            raise InputError(f"voxel_size {voxel_size!r}: must be a positive number", param="voxel_size")
        return evaluate_scan(xyz, gt, pred, voxel_size)
    return scores(gt, pred)


__all__ = [
    "AP_THRESHOLDS",
    "METRICS",
    "Contingency",
    "ap_scores",
    "as_labels",
    "contingency",
    "evaluate",
    "evaluate_scan",
    "info_scores",
    "instance_ious",
    "match_scores",
    "mean_row",
    "scores",
]
