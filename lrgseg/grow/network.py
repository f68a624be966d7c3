"""The LRGNet network (paper section III-B) and its self-describing checkpoint file.

Two point-wise branches encode the region's inlier points and its neighbour (frontier) points; their
max-pooled outputs form one global feature that, together with each point's early (second-layer)
feature, drives a *remove* head on inliers and an *add* head on neighbours.

The reference concatenates the global feature to every point before the first head layer, so that
layer costs ``P x (G + S) x H`` per sample.  A linear layer on a concatenation is the sum of two
linear layers, so here the global part ``W_g g`` is computed once per sample and broadcast: the
per-point cost drops to ``P x S x H`` (S = 64 instead of 1088) with identical expressive power.
That also lets the engine score *every* frontier point with a global feature from a sample of them.
"""

from __future__ import annotations

import functools
import hashlib
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch import nn

from lrgseg.core.features import FEATURE_COLUMNS
from lrgseg.errors import LrgsegError

CHECKPOINT_FORMAT = "lrgseg-lrgnet"
CHECKPOINT_VERSION = 1


@dataclass
class ModelConfig:
    """Everything a checkpoint must agree on with the code that runs it."""

    feature_columns: tuple[str, ...] = FEATURE_COLUMNS
    encoder_widths: tuple[int, ...] = (64, 64, 64, 128, 512)
    head_widths: tuple[int, ...] = (256, 128)
    skip_layer: int = 1  #: index of the encoder layer whose output feeds the heads per point
    inlier_points: int = 256  #: I, points sampled from the region per step
    neighbor_points: int = 256  #: J, points sampled from the frontier per step
    coordinates: str = "voxel-units"  #: how xyz enters the features (see lrgseg.core.features)
    region_radius: float = 0.0  #: > 0: shrink xyz of regions wider than this many voxels (see LRGNet.region_frame)
    reach: int = 1  #: growing neighbourhood (Chebyshev voxels) this network runs with (see lrgseg.grow.engine)
    plane_distance: bool = False  #: add each point's distance to the inliers' plane as an input (see RegionFrame)
    add_prior: float = 0.5  #: share of positive add targets in the training samples (see step_logits)
    remove_prior: float = 0.5  #: share of positive remove targets in the training samples
    colour_scale: float = 1.0  #: colour inputs (region-centred) are multiplied by this (see LRGNet._inputs)
    normal_reach: int = 1  #: the voxel block of the normals it is given (see lrgseg.core.features.voxel_block_normals)
    normals_k: int = 0  #: > 0: it was given normals over this many nearest raw points instead (see knn_normals)
    min_points: int = 10  #: the fill-in it was chosen with: the default of ``--min-points`` (see lrgseg.baselines)
    #: touching segments of at least this many points that it would grow into each other are joined after
    #: growing (0: never): the default of ``--join-min-points`` (see lrgseg.grow.search.join_split_regions)
    join_min_points: int = 0

    @property
    def num_features(self) -> int:
        return len(self.feature_columns)

    @property
    def input_width(self) -> int:
        """Columns the encoders eat: the features, plus the plane distance when enabled."""
        return self.num_features + int(self.plane_distance)

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        """A configuration from a checkpoint's dict, every value checked (a checkpoint is user input)."""
        if not isinstance(data, dict):
            raise LrgsegError(f"checkpoint configuration is a {type(data).__name__}, not a dict")
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(data) - known
        if unknown:
            raise LrgsegError(f"checkpoint has unknown configuration keys {sorted(map(str, unknown))}; upgrade lrgseg")
        data = dict(data)
        for key in ("feature_columns", "encoder_widths", "head_widths"):
            if key in data:
                if not isinstance(data[key], (list, tuple)):
                    raise LrgsegError(f"checkpoint configuration {key!r} = {data[key]!r}: must be a list")
                data[key] = tuple(data[key])
        config = cls(**data)
        config.validate()
        return config

    def validate(self) -> None:
        """Refuse values that would crash or silently misbehave when the network runs, by name."""

        def bad(key: str, rule: str) -> LrgsegError:
            return LrgsegError(f"checkpoint configuration {key!r} = {getattr(self, key)!r}: must be {rule}")

        def integer(value) -> bool:
            return isinstance(value, int) and not isinstance(value, bool)

        def number(value) -> bool:
            return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)

        if not all(isinstance(name, str) for name in self.feature_columns):
            raise bad("feature_columns", "a list of feature names")
        for key in ("encoder_widths", "head_widths"):
            if not getattr(self, key) or not all(integer(w) and w >= 1 for w in getattr(self, key)):
                raise bad(key, "a non-empty list of positive integers")
        for key in ("inlier_points", "neighbor_points", "reach", "normal_reach"):
            if not (integer(getattr(self, key)) and getattr(self, key) >= 1):
                raise bad(key, "an integer >= 1")
        for key in ("min_points", "join_min_points", "normals_k"):
            if not (integer(getattr(self, key)) and getattr(self, key) >= 0):
                raise bad(key, "an integer >= 0")
        if not (integer(self.skip_layer) and 0 <= self.skip_layer < len(self.encoder_widths)):
            raise bad("skip_layer", f"an encoder layer index, 0 to {len(self.encoder_widths) - 1}")
        for key in ("add_prior", "remove_prior"):
            if not (number(getattr(self, key)) and 0 < getattr(self, key) < 1):
                raise bad(key, "a share strictly between 0 and 1")
        for key in ("region_radius", "colour_scale"):
            if not (number(getattr(self, key)) and getattr(self, key) >= 0):
                raise bad(key, "a finite number >= 0")
        if not isinstance(self.plane_distance, bool):
            raise bad("plane_distance", "true or false")
        if not isinstance(self.coordinates, str):
            raise bad("coordinates", "a name")


class MLP(nn.Sequential):
    """Linear layers and ReLUs in sequence (``nn.Sequential``'s parameters and names, so checkpoints
    load unchanged), run by calling the kernels directly: a greedy step runs about twenty small layers
    on a few hundred rows, where nn.Module's per-call bookkeeping is a share of the step worth saving
    (docs/experiments/engine-speed.md)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self:
            if type(layer) is nn.Linear:
                x = nn.functional.linear(x, layer.weight, layer.bias)
            elif type(layer) is nn.ReLU:
                x = torch.relu_(x)  # in place: x is always fresh (a layer's output, or Head's sum)
            else:
                x = layer(x)
        return x


def _mlp(widths: list[int], final_activation: bool) -> MLP:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
        layers.append(nn.Linear(a, b))
        if final_activation or i < len(widths) - 2:
            layers.append(nn.ReLU())
    return MLP(*layers)


class Encoder(nn.Module):
    """Shared per-point MLP; returns the skip-layer feature and the last-layer feature."""

    def __init__(self, in_features: int, widths: tuple[int, ...], skip_layer: int):
        super().__init__()
        self.early = _mlp([in_features, *widths[: skip_layer + 1]], final_activation=True)
        self.late = _mlp(list(widths[skip_layer:]), final_activation=True)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        early = self.early(x)
        return early, self.late(early)


class Head(nn.Module):
    """Per-point binary classifier whose first layer is split into a global and a per-point part."""

    def __init__(self, global_width: int, point_width: int, widths: tuple[int, ...]):
        super().__init__()
        self.global_proj = nn.Linear(global_width, widths[0])
        self.point_proj = nn.Linear(point_width, widths[0], bias=False)
        self.rest = MLP(nn.ReLU(), _mlp([*widths, 1], final_activation=False))

    def forward(self, global_part: torch.Tensor, point_feature: torch.Tensor) -> torch.Tensor:
        """``global_part``: (..., H) already projected; ``point_feature``: (..., P, S) -> logits (..., P)."""
        return self.rest(self.point_proj(point_feature) + global_part.unsqueeze(-2)).squeeze(-1)

    def rows(self, g: torch.Tensor, point_feature: torch.Tensor, owner: torch.Tensor) -> torch.Tensor:
        """Logits (N,) of point features (N, S), row n belonging to sample ``owner[n]`` of ``g`` (B, G)."""
        return self.rest(self.point_proj(point_feature) + per_row(self.global_proj(g), owner)).squeeze(-1)


#: Plane distances are clipped at this many voxels: beyond it a point is simply "off the plane".
PLANE_CLIP = 8.0


@dataclass
class RegionFrame:
    """Per-sample quantities derived from the sampled inliers that every input of the sample uses.

    The plane distance exists because the median-centred features hide the region's absolute
    orientation: the object points a table region wrongly takes have the table's normal and differ
    only in their height above it (docs/design.md).
    """

    scale: torch.Tensor  #: (B,) coordinate divisor
    centroid: torch.Tensor | None = None  #: (B, 3) inlier centroid, median-centred voxel units
    normal: torch.Tensor | None = None  #: (B, 3) unit normal of the inliers' plane


class LRGNet(nn.Module):
    """Add/remove classifier for one region-growing step."""

    def __init__(self, config: ModelConfig | None = None):
        super().__init__()
        self.config = config or ModelConfig()
        c = self.config
        skip_width = c.encoder_widths[c.skip_layer]
        global_width = 2 * c.encoder_widths[-1]
        self.inlier_encoder = Encoder(c.input_width, c.encoder_widths, c.skip_layer)
        self.neighbor_encoder = Encoder(c.input_width, c.encoder_widths, c.skip_layer)
        self.remove_head = Head(global_width, skip_width, c.head_widths)
        self.add_head = Head(global_width, skip_width, c.head_widths)
        gain = torch.tensor([c.colour_scale if name in ("r", "g", "b") else 1.0 for name in c.feature_columns])
        self.register_buffer("feature_gain", gain, persistent=False)  # not in state_dict: a config setting
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)

    def region_frame(self, inliers: torch.Tensor) -> RegionFrame:
        """What each sample's sampled inliers (B, I, F) say about its region, for scaling every input.

        Coordinate scale: a region hundreds of voxels wide puts its frontier hundreds of voxels from
        its median, far outside what small regions teach the network (measured: the add probability
        of correct frontier points of a growing table fell from 0.9 to 0.1).  With ``region_radius``
        R0 > 0, coordinates are divided by max(1, R / R0), R the 90th percentile of the inliers'
        distance to the median, so small regions keep exact voxel units and big ones look like
        R0-wide ones.

        Plane: the least-squares plane of the inliers (centroid and smallest-eigenvalue direction).
        """
        xyz = inliers[..., :3]
        if self.config.region_radius > 0:
            radius = _quantile_90(torch.linalg.vector_norm(xyz, dim=-1))
            scale = torch.clamp(radius / self.config.region_radius, min=1.0)
        else:
            scale = inliers.new_ones(inliers.shape[:-2])
        if not self.config.plane_distance:
            return RegionFrame(scale)
        centroid = xyz.mean(dim=-2)
        d = xyz - centroid[..., None, :]
        _, vectors = torch.linalg.eigh(d.transpose(-1, -2) @ d)
        return RegionFrame(scale, centroid, vectors[..., 0])

    def _inputs(self, x: torch.Tensor, frame: RegionFrame, owner: torch.Tensor | None = None) -> torch.Tensor:
        """Encoder inputs of points ``x`` (B, P, F), or (N, F) with ``owner`` giving each point's sample.

        The colour columns are scaled by ``config.colour_scale``: the inputs are centred on the region's
        median, so this scales every colour difference the network sees, as if the scan's colour
        contrast were that much lower (a calibration for sensors whose colour varies more within an
        object than the training scenes' did, see MODEL_CARD.md)."""
        pick = (lambda t: t[:, None]) if owner is None else (lambda t: per_row(t, owner))
        columns = [x[..., :3] / pick(frame.scale)[..., None], x[..., 3:] * self.feature_gain[3:]]
        if frame.normal is not None:
            offset = ((x[..., :3] - pick(frame.centroid)) * pick(frame.normal)).sum(-1).abs()
            columns.append((offset.clamp(max=PLANE_CLIP) / PLANE_CLIP)[..., None])
        return torch.cat(columns, dim=-1)

    def global_feature(self, inliers: torch.Tensor, neighbors: torch.Tensor):
        """Encode the sampled sets (B, I, F) and (B, J, F); return the global feature, the skip
        features and the :class:`RegionFrame` of each sample."""
        frame = self.region_frame(inliers)
        in_early, in_late = self.inlier_encoder(self._inputs(inliers, frame))
        nb_early, nb_late = self.neighbor_encoder(self._inputs(neighbors, frame))
        g = torch.cat([in_late.amax(dim=-2), nb_late.amax(dim=-2)], dim=-1)
        return g, in_early, nb_early, frame

    def forward(self, inliers: torch.Tensor, neighbors: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Remove logits (B, I) for the inliers and add logits (B, J) for the neighbours."""
        g, in_early, nb_early, _ = self.global_feature(inliers, neighbors)
        remove = self.remove_head(self.remove_head.global_proj(g), in_early)
        add = self.add_head(self.add_head.global_proj(g), nb_early)
        return remove, add

    def step_logits(
        self,
        frame: RegionFrame,
        inliers: torch.Tensor,
        inlier_owner: torch.Tensor,
        neighbors: torch.Tensor,
        neighbor_owner: torch.Tensor,
        sampled: torch.Tensor,
        candidates: torch.Tensor,
        candidate_owner: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Remove logits for ``candidates`` and add logits for ``neighbors``: what :meth:`forward`
        gives them with the same global feature, :meth:`prior_logit` included.

        Rows (N, F) of several samples, ``*_owner`` naming each row's sample.  The engine decides on
        every frontier point, not only the J sampled ones.  ``inliers`` are the distinct points of
        each inlier sample and ``neighbors[sampled]`` those of each neighbour sample: max-pooling is
        blind to the duplicates a small pool is padded with, so each point goes through the encoder
        once, and the neighbours' early features serve both the add head and the pooling.
        ``frame`` comes from the full (padded) inlier samples, which it does see.
        """
        batch = len(frame.scale)
        in_early = self.inlier_encoder.early(
            self._inputs(torch.cat([inliers, candidates]), frame, torch.cat([inlier_owner, candidate_owner]))
        )
        in_pool = _segment_max(self.inlier_encoder.late(in_early[: len(inliers)]), inlier_owner, batch)
        nb_early = self.neighbor_encoder.early(self._inputs(neighbors, frame, neighbor_owner))
        nb_pool = _segment_max(self.neighbor_encoder.late(nb_early[sampled]), neighbor_owner[sampled], batch)
        g = torch.cat([in_pool, nb_pool], dim=-1)
        remove = self.remove_head.rows(g, in_early[len(inliers) :], candidate_owner) + self.prior_logit("remove")
        add = self.add_head.rows(g, nb_early, neighbor_owner) + self.prior_logit("add")
        return remove, add

    def prior_logit(self, head: str) -> float:
        """Logit offset that turns the class-balanced training's scores into probabilities under the
        real class frequencies: balancing trains the heads as if both classes were equally common,
        but 75 % of frontier points belong to the region and 3 % of inliers must go (measured on the
        bundled model's samples); without the offset greedy growing stops far too early."""
        prior = self.config.add_prior if head == "add" else self.config.remove_prior
        return math.log(prior / (1.0 - prior))


def _quantile_90(values: torch.Tensor) -> torch.Tensor:
    """``torch.quantile(values, 0.9, dim=-1)`` from the top tenth only: a partial top-k is cheaper
    than the full sort that quantile does, for the same two order statistics and the same
    interpolation weight (computed in the values' precision, as quantile computes it)."""
    n = values.shape[-1]
    lo, weight = _quantile_rank(n, values.dtype)
    top = values.topk(n - lo, dim=-1).values  # descending: [-1] is sorted[lo], [-2] is sorted[lo + 1]
    upper = top[..., -2] if n - lo > 1 else top[..., -1]
    return torch.lerp(top[..., -1], upper, weight)


@functools.lru_cache(maxsize=64)
def _quantile_rank(n: int, dtype: torch.dtype) -> tuple[int, float]:
    """The 0.9 quantile's lower rank and interpolation weight among ``n`` values of ``dtype``, as
    ``torch.quantile`` computes them (once per sample size: greedy asks at every step)."""
    rank = torch.tensor(0.9, dtype=dtype) * (n - 1)
    lo = int(rank.floor())
    return lo, float(rank - lo)


def per_row(values: torch.Tensor, owner: torch.Tensor) -> torch.Tensor:
    """``values[owner]``: the per-sample ``values`` (B, ...) for each row of a stack of samples; with one
    sample (greedy growing) ``values`` itself, which broadcasts exactly as the gather would."""
    return values if values.shape[0] == 1 else values[owner]


def _segment_max(values: torch.Tensor, owner: torch.Tensor, batch: int) -> torch.Tensor:
    """Per-sample max (batch, W) of rows ``values`` (N, W), row n belonging to sample ``owner[n]``."""
    if batch == 1 and values.shape[0]:
        return values.amax(dim=0, keepdim=True)
    out = values.new_zeros(batch, values.shape[1])
    return out.scatter_reduce_(0, owner[:, None].expand(-1, values.shape[1]), values, "amax", include_self=False)


def _balanced_bce(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean loss over the positives plus mean over the negatives, across the batch."""
    per_point = nn.functional.binary_cross_entropy_with_logits(logits, target.float(), reduction="none")
    pos = target.bool()
    loss = per_point.new_zeros(())
    if pos.any():
        loss = loss + per_point[pos].mean()
    if (~pos).any():
        loss = loss + per_point[~pos].mean()
    return loss


def step_loss(remove_logits, add_logits, remove_target, add_target) -> torch.Tensor:
    """Class-balanced cross-entropy on both heads.  The reference balances only the remove head; with
    a tight frontier most neighbours belong to the region too (measured: 80-97 % on synthetic scenes),
    so an unbalanced add loss would learn to add everything."""
    return _balanced_bce(add_logits, add_target) + _balanced_bce(remove_logits, remove_target)


@dataclass
class Checkpoint:
    model: LRGNet
    meta: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def digest(self) -> str:
        return self.meta.get("sha256", "")


def save_checkpoint(model: LRGNet, path: str | Path, meta: dict | None = None) -> None:
    """Write a versioned checkpoint that carries its own configuration (atomically)."""
    path = Path(path)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "config": asdict(model.config),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "meta": dict(meta or {}),
    }
    from lrgseg.io.atomic import atomic_output  # lrgseg.io pulls in the readers

    with atomic_output(path) as stream:
        torch.save(payload, stream)


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu", overrides: dict | None = None) -> Checkpoint:
    """Load and validate a checkpoint; refuse clearly when it does not match this code.

    ``overrides`` replace stored settings that do not change the weights' shapes (e.g. ``colour_scale``)."""
    path = Path(path)
    if not path.is_file():
        raise LrgsegError(f"{path}: model file not found")
    raw = path.read_bytes()
    try:
        import io

        payload = torch.load(io.BytesIO(raw), map_location=device, weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt or foreign files
        raise LrgsegError(f"{path}: not an lrgseg model checkpoint ({type(exc).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise LrgsegError(f"{path}: not an lrgseg model checkpoint")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise LrgsegError(
            f"{path}: checkpoint version {payload.get('version')} is not supported "
            f"(this lrgseg reads version {CHECKPOINT_VERSION})"
        )
    for key in ("config", "state_dict", "meta"):
        value = payload.get(key, {} if key == "meta" else None)
        if not isinstance(value, dict):
            what = "missing" if key not in payload else f"a {type(value).__name__}, not a dict"
            raise LrgsegError(f"{path}: damaged checkpoint: {key!r} is {what}")
    try:
        config = ModelConfig.from_dict({**payload["config"], **(overrides or {})})
    except LrgsegError as exc:
        raise LrgsegError(f"{path}: {exc}") from None
    if tuple(config.feature_columns) != FEATURE_COLUMNS:
        raise LrgsegError(
            f"{path}: model expects features {list(config.feature_columns)}, "
            f"this lrgseg computes {list(FEATURE_COLUMNS)}"
        )
    if config.coordinates != "voxel-units":
        raise LrgsegError(f"{path}: model uses coordinates {config.coordinates!r}; lrgseg computes 'voxel-units'")
    state = payload["state_dict"]
    for name, value in state.items():
        if not isinstance(value, torch.Tensor):
            raise LrgsegError(f"{path}: damaged checkpoint: weight {name!r} is a {type(value).__name__}, not a tensor")
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise LrgsegError(f"{path}: damaged checkpoint: weight {name!r} holds NaN or infinite values")
    model = LRGNet(config)
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise LrgsegError(
            f"{path}: weights do not match the stored configuration: {' '.join(str(exc).split())}"
        ) from None
    model.to(device).eval()
    meta = dict(payload.get("meta", {}))
    meta["sha256"] = hashlib.sha256(raw).hexdigest()
    return Checkpoint(model=model, meta=meta, path=path)
