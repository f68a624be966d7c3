"""Headless PNG previews of a labelling: a top view and an oblique view, optionally beside the ground truth.

Why a hand-made projection instead of mplot3d or a scatter plot: matplotlib draws every marker as
a path, which takes many seconds for 200k points, and mplot3d draws far points over near ones.
Here each view is rasterised with numpy (orthographic projection and a z-buffer) and shown
with ``imshow``: well under a second per view.
When the ground truth is given, every predicted instance matched to a ground-truth instance
(IoU > 0.5, the evaluation's matching) takes that instance's colour, so agreement shows as equal
colours and errors stand out.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from lrgseg.evaluation.scores import contingency, instance_ious
from lrgseg.io.atomic import atomic_output
from lrgseg.optional import optional_import

MAX_POINTS = 200_000
GREY = (0.72, 0.72, 0.72)


def palette(n: int) -> np.ndarray:
    """``n`` distinct RGB colours: matplotlib's tab20 (strong shades first), then golden-angle hues."""
    matplotlib = optional_import("matplotlib.colors", "preview", "drawing instances")
    tab = np.array(optional_import("matplotlib", "preview", "drawing instances").colormaps["tab20"].colors)
    base = np.concatenate([tab[0::2], tab[1::2]])  # the 10 strong, then the 10 light shades
    base = np.delete(base, [7, 17], axis=0)  # tab20's greys look like "no instance"
    if n <= len(base):
        return base[:n]
    k = np.arange(n - len(base))
    hsv = np.stack([(k * 0.618034) % 1.0, 0.55 + 0.4 * ((k // 7) % 2), 0.95 - 0.25 * ((k // 3) % 2)], axis=1)
    return np.concatenate([base, matplotlib.hsv_to_rgb(hsv)])


def _colours(labels: np.ndarray, slot_of: dict[int, int] | None = None) -> np.ndarray:
    """RGB per point: instance ``k`` gets palette slot ``slot_of[k]`` (the others the next free
    slots, in label order), ``-1`` grey."""
    ids = np.unique(labels[labels >= 0])
    slots = dict(slot_of or {})
    used, nxt = set(slots.values()), 0
    for i in ids.tolist():
        if i not in slots:
            while nxt in used:
                nxt += 1
            slots[i] = nxt
            used.add(nxt)
    out = np.tile(np.array(GREY), (len(labels), 1))
    if len(ids):
        lookup = np.array([slots[i] for i in ids.tolist()])
        colours = palette(int(lookup.max()) + 1)
        valid = labels >= 0
        out[valid] = colours[lookup[np.searchsorted(ids, labels[valid])]]
    return out


def _matched_slots(gt: np.ndarray, pred: np.ndarray) -> tuple[dict[int, int], dict[int, int]]:
    """Palette slots: ground truth by descending size; a matched prediction shares its instance's slot."""
    c = contingency(gt, pred)
    gt_slot = {int(c.gt_ids[r]): s for s, r in enumerate(np.argsort(-c.gt_sizes, kind="stable"))}
    rows, cols, iou, _, _ = instance_ious(c)
    hit = iou > 0.5
    pred_slot = {int(c.pred_ids[j]): gt_slot[int(c.gt_ids[i])] for i, j in zip(rows[hit], cols[hit])}
    return gt_slot, pred_slot


def _support_plane(
    xyz: np.ndarray, rng: np.random.Generator, tries: int = 256
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Normal, a point and the signed distances of all points for the plane holding the most points
    (a vectorised RANSAC on at most 20k of them); None where the points span no plane (a pole, a line)."""
    sample = xyz[rng.choice(len(xyz), min(len(xyz), 20_000), replace=False)]
    tol = 0.005 * float(np.linalg.norm(np.ptp(sample, axis=0)))
    a, b, c = (sample[rng.integers(0, len(sample), tries)] for _ in range(3))
    normals = np.cross(b - a, c - a)
    length = np.linalg.norm(normals, axis=1)
    normals = normals[length > 0] / length[length > 0, None]
    a = a[length > 0]
    if not len(a):
        return None
    offsets = np.einsum("ij,ij->i", a, normals)
    counts = (np.abs(sample @ normals.T - offsets) < tol).sum(axis=0)
    best = int(np.argmax(counts))
    return normals[best], a[best], (xyz - a[best]) @ normals[best]


def up_rotation(xyz: np.ndarray, seed: int = 0) -> np.ndarray:
    """A rotation that turns the scene's "up" to +z, so that camera-frame scans are seen from above.

    Up is the normal of the plane holding most points (floor, table, terrain) unless that plane is
    within 30 degrees of horizontal already, in which case the data is taken to be z-up.  Data that
    is not z-up is nearly always in a camera frame, sensor at the origin, and the sensor sees the
    top of the support: so up points to the origin's side of the plane (to the side with more
    off-plane points when the origin lies on the plane).
    """
    if len(xyz) < 3:
        return np.eye(3)
    found = _support_plane(xyz, np.random.default_rng(seed))
    if found is None or abs(found[0][2]) > np.cos(np.radians(30)):
        return np.eye(3)
    up, point, dist = found
    extent = float(np.linalg.norm(np.ptp(xyz, axis=0)))
    origin_side = float(-point @ up)
    if abs(origin_side) > 0.01 * extent:
        up = up * np.sign(origin_side)
    else:
        off = dist[np.abs(dist) > 0.01 * extent]
        up = up if (off > 0).sum() >= (off < 0).sum() else -up
    z = np.array([0.0, 0.0, 1.0])
    axis, cos = np.cross(up, z), float(up @ z)
    sin = float(np.linalg.norm(axis))
    if sin < 1e-9:
        return np.eye(3) if cos > 0 else np.diag([1.0, -1.0, -1.0])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + k + k @ k * ((1 - cos) / sin**2)


def _raster(
    xyz: np.ndarray, colours: np.ndarray, azimuth: float, elevation: float, width: int = 720
) -> tuple[np.ndarray, float]:
    """An RGB image of an orthographic view from ``azimuth``/``elevation`` degrees (each pixel shows
    its nearest point: a z-buffer; every point drawn as a small square and shaded by depth), and
    its scale in pixels per file unit."""
    az, el = np.radians(azimuth), np.radians(elevation)
    right = np.array([np.cos(az), np.sin(az), 0.0])
    toward = np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])  # to the viewer
    up = np.cross(toward, right)  # right, up, toward: a right-handed screen frame
    x, y, depth = xyz @ right, xyz @ up, xyz @ toward
    span = max(float(np.ptp(x)), float(np.ptp(y)), 1e-12)
    scale = (width - 8) / span
    radius = int(np.clip(round(0.6 * width / np.sqrt(max(len(xyz), 1))), 1, 3))
    w = int(np.ptp(x) * scale) + 2 * radius + 1
    h = int(np.ptp(y) * scale) + 2 * radius + 1
    px = ((x - x.min()) * scale).astype(np.int64) + radius
    py = ((y.max() - y) * scale).astype(np.int64) + radius
    offsets = np.arange(-radius, radius + 1)
    dx, dy = (o.ravel() for o in np.meshgrid(offsets, offsets))
    pixel = ((py[:, None] + dy) * w + px[:, None] + dx).ravel()
    point = np.repeat(np.arange(len(xyz)), len(dx))
    nearest = np.full(h * w, -np.inf)
    np.maximum.at(nearest, pixel, depth[point])  # a z-buffer without sorting
    shown = depth[point] == nearest[pixel]
    # Depth shading: nearer (or, from the top, higher) points brighter, a cue for the 3-D shape.
    shade = 0.6 + 0.4 * (depth - depth.min()) / max(float(np.ptp(depth)), 1e-12)
    image = np.ones((h * w, 3))
    image[pixel[shown]] = colours[point[shown]] * shade[point[shown], None]
    return image.reshape(h, w, 3), scale


def _nice_length(span: float) -> float:
    """A 1-2-5 length of about a fifth of ``span``, for the scale bar."""
    target = max(span / 5.0, 1e-12)
    exponent = np.floor(np.log10(target))
    steps = np.array([1.0, 2.0, 5.0, 10.0]) * 10.0**exponent
    return float(steps[np.argmin(np.abs(steps - target))])


def _view(ax, xyz: np.ndarray, colours: np.ndarray, azimuth: float, elevation: float, unit: str | None) -> None:
    """One view, its axes in file units (from the view's lower left corner) and a scale bar."""
    AnchoredSizeBar = optional_import(
        "mpl_toolkits.axes_grid1.anchored_artists", "preview", "a preview"
    ).AnchoredSizeBar

    from lrgseg.units import length, symbol

    image, scale = _raster(xyz, colours, azimuth, elevation)
    h, w = image.shape[:2]
    ax.imshow(image, interpolation="antialiased", extent=(0.0, w / scale, 0.0, h / scale))
    ax.tick_params(labelsize=7)
    ax.set_xlabel(symbol(unit), fontsize=7)
    bar = _nice_length(w / scale)
    label = length(bar, unit).replace(" (file units)", " file units")
    ax.add_artist(
        AnchoredSizeBar(
            ax.transData,
            bar,
            label,
            "lower left",
            size_vertical=0.01 * h / scale,
            frameon=True,
            fontproperties={"size": 8},
        )
    )


def render_preview(
    xyz: np.ndarray,
    labels: np.ndarray,
    path: str | Path,
    *,
    gt: np.ndarray | None = None,
    title: str | None = None,
    max_points: int = MAX_POINTS,
    seed: int = 0,
    replace: bool = True,
    unit: str | None = None,
) -> Path:
    """Write a PNG with a top view and an oblique view of ``labels``; with ``gt``, the ground truth
    is drawn beside it in matching colours (``-1`` in grey).  "Top" looks down the scene's up
    direction (:func:`up_rotation`), which is z for terrain and rooms and the table normal for a
    camera-frame table-top scan.

    At most ``max_points`` points are drawn (a fixed random subset), so that any cloud takes a few
    seconds. Axes and scale bars are in the file's units (``unit`` names them: "metre", "foot").
    The PNG is written atomically; ``replace=False`` refuses to replace an existing file.
    """
    Figure = optional_import("matplotlib.figure", "preview", "a preview").Figure  # no pyplot: no global state

    xyz = np.asarray(xyz, dtype=np.float64)
    labels = np.asarray(labels).astype(np.int64).ravel()
    if len(labels) != len(xyz) or (gt is not None and len(gt) != len(xyz)):
        raise ValueError(f"{len(xyz)} points but {len(labels)} labels" + ("" if gt is None else f", {len(gt)} truths"))
    finite = np.isfinite(xyz).all(axis=1)
    keep = np.flatnonzero(finite)
    if len(keep) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(keep, max_points, replace=False))
    if gt is not None:
        gt = np.asarray(gt).astype(np.int64).ravel()
        gt_slot, pred_slot = _matched_slots(gt, labels)
        panels = [
            ("prediction", _colours(labels[keep], pred_slot)),
            ("ground truth", _colours(gt[keep], gt_slot)),
        ]
    else:
        panels = [("labels", _colours(labels[keep]))]
    pts = (xyz[keep] - xyz[keep].mean(axis=0)) @ up_rotation(xyz[keep], seed).T
    fig = Figure(figsize=(6.0 * len(panels), 9.0))
    axes = fig.subplots(2, len(panels), squeeze=False)
    n_pred = len(np.unique(labels[labels >= 0]))
    for col, (name, colours) in enumerate(panels):
        count = n_pred if col == 0 else len(np.unique(gt[gt >= 0]))
        _view(axes[0, col], pts, colours, 0.0, 90.0, unit)
        axes[0, col].set_title(f"{name}: {count} instances, top", fontsize=10)
        _view(axes[1, col], pts, colours, -35.0, 35.0, unit)
        axes[1, col].set_title(f"{name}, oblique", fontsize=10)
    if title:
        fig.suptitle(title, fontsize=12)
    with warnings.catch_warnings():  # a pole or a line leaves no room for a tight layout: keep the default
        warnings.filterwarnings("ignore", message="Tight layout not applied")
        fig.tight_layout()
    path = Path(path)
    with atomic_output(path, replace=replace) as stream:
        fig.savefig(stream, format="png", dpi=110)
    return path


__all__ = ["palette", "render_preview", "up_rotation"]
