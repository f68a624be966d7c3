"""One region's step in numpy: what :meth:`lrgseg.grow.network.LRGNet.step_logits` computes for a
single sample, which is every step of greedy growing on the CPU.

Why a second form of the same arithmetic: a greedy step runs about twenty small layers on a few
hundred rows, and torch's per-call dispatch (several µs each, about 100 calls a step) costs more than
the arithmetic itself; numpy's calls cost a fraction of that and its matrix product is as fast here
(docs/experiments/engine-speed.md, round 4).  Training, batches of regions and CUDA keep the torch
form, and ``tests/test_cpu_step.py`` holds the two to the same logits.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.special import expit
from torch import nn

from lrgseg.grow.network import PLANE_CLIP, LRGNet, _quantile_rank


def _layers(mlp: nn.Sequential) -> list[tuple[np.ndarray, np.ndarray | None] | None]:
    """An MLP as a list of (W^T, bias) for each linear layer and None for each ReLU, float32."""
    out: list[tuple[np.ndarray, np.ndarray | None] | None] = []
    for layer in mlp:
        if isinstance(layer, nn.Linear):
            out.append(_linear(layer))
        elif isinstance(layer, nn.ReLU):
            out.append(None)
        elif isinstance(layer, nn.Sequential):
            out += _layers(layer)
        else:  # pragma: no cover - the network is built of linear layers and ReLUs only
            raise TypeError(f"no numpy form for {type(layer).__name__}")
    return out


def _linear(layer: nn.Linear) -> tuple[np.ndarray, np.ndarray | None]:
    weight = np.ascontiguousarray(layer.weight.detach().cpu().numpy().T, dtype=np.float32)
    bias = None if layer.bias is None else layer.bias.detach().cpu().numpy().astype(np.float32)
    return weight, bias


def _run(layers, x: np.ndarray) -> np.ndarray:
    """The rows ``x`` through :func:`_layers`' list."""
    for layer in layers:
        if layer is None:
            x = np.maximum(x, 0, out=x)  # in place: x is always a fresh product or sum
        else:
            x = x @ layer[0]
            if layer[1] is not None:
                x += layer[1]
    return x


class CpuStep:
    """The weights of an :class:`LRGNet` as numpy arrays, and its step for one region."""

    def __init__(self, model: LRGNet):
        c = model.config
        self.region_radius = float(c.region_radius)
        self.plane_distance = bool(c.plane_distance)
        self.gain = model.feature_gain[3:].detach().cpu().numpy().astype(np.float32)
        self.encoders = [(_layers(e.early), _layers(e.late)) for e in (model.inlier_encoder, model.neighbor_encoder)]
        self.heads = [
            (_linear(h.global_proj), _linear(h.point_proj)[0], _layers(h.rest), model.prior_logit(name))
            for h, name in ((model.remove_head, "remove"), (model.add_head, "add"))
        ]

    def frame(self, padded: np.ndarray) -> tuple[np.float32, np.ndarray | None, np.ndarray | None]:
        """:meth:`LRGNet.region_frame` of one (I, F) inlier sample: scale, centroid, normal."""
        xyz = padded[:, :3]
        scale = np.float32(1.0)
        if self.region_radius > 0:
            radius = _quantile_90(np.sqrt((xyz * xyz).sum(axis=1)))
            scale = max(radius / np.float32(self.region_radius), np.float32(1.0))
        if not self.plane_distance:
            return scale, None, None
        centroid = xyz.mean(axis=0)
        d = xyz - centroid
        _, vectors = np.linalg.eigh(d.T @ d)
        return scale, centroid, vectors[:, 0]

    def inputs(self, x: np.ndarray, scale, centroid, normal) -> np.ndarray:
        """:meth:`LRGNet._inputs` of rows (N, F) of one sample."""
        columns = [x[:, :3] / scale, x[:, 3:] * self.gain]
        if normal is not None:
            offset = np.abs(((x[:, :3] - centroid) * normal).sum(axis=1))
            columns.append((np.minimum(offset, np.float32(PLANE_CLIP)) / np.float32(PLANE_CLIP))[:, None])
        return np.concatenate(columns, axis=1)

    def probabilities(
        self,
        features: np.ndarray,
        median: np.ndarray,
        padded: np.ndarray,
        inliers: np.ndarray,
        frontier: np.ndarray,
        sampled: np.ndarray,
        candidates: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Remove probabilities of ``candidates`` and add probabilities of ``frontier`` (point
        indices into the float32 ``features``), with the global feature of the inlier sample
        ``padded`` (its distinct points ``inliers``) and the frontier positions ``sampled``."""
        scale, centroid, normal = self.frame(features[padded] - median)
        n_in, n_cand = len(inliers), len(candidates)
        x = self.inputs(features[np.concatenate([inliers, candidates, frontier])] - median, scale, centroid, normal)
        (in_early_layers, in_late), (nb_early_layers, nb_late) = self.encoders
        in_early = _run(in_early_layers, x[: n_in + n_cand])
        nb_early = _run(nb_early_layers, x[n_in + n_cand :])
        g = np.concatenate([_pooled(in_late, in_early[:n_in]), _pooled(nb_late, nb_early[sampled])])
        (remove_head, add_head) = self.heads
        remove = _head(remove_head, g, in_early[n_in:])
        add = _head(add_head, g, nb_early)
        return expit(remove).astype(np.float64), expit(add).astype(np.float64)


def _pooled(layers, x: np.ndarray) -> np.ndarray:
    """``_run(layers, x).max(axis=0)`` for layers that end in a linear layer and a ReLU, with that
    layer's bias and the ReLU applied after the max: both are monotone, so the result is the same
    to the bit for one row's work instead of every row's."""
    *body, (weight, bias), last = layers
    assert last is None, "the late encoder ends in a ReLU"
    pooled = (_run(body, x) @ weight).max(axis=0)
    if bias is not None:
        pooled += bias
    return np.maximum(pooled, 0, out=pooled)


def _head(head, g: np.ndarray, point_feature: np.ndarray) -> np.ndarray:
    """Head.rows for one sample: logits (N,) with the prior logit added."""
    (global_weight, global_bias), point_weight, rest, prior = head
    x = point_feature @ point_weight
    x += g @ global_weight + global_bias
    return _run(rest, x)[:, 0] + np.float32(prior)


def _quantile_90(values: np.ndarray) -> np.float32:
    """``torch.quantile(values, 0.9)`` of a float32 vector, with torch's rank, weight and lerp."""
    n = len(values)
    lo, weight = _quantile_rank(n, torch.float32)
    part = np.partition(values, lo)  # one rank: numpy's partition at several ranks is far slower
    a, w = part[lo], np.float32(weight)
    b = part[lo + 1 :].min() if lo + 1 < n else a  # the next order statistic
    return a + w * (b - a) if w < 0.5 else b - (b - a) * (np.float32(1) - w)
