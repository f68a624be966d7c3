"""Preview PNGs: valid images, the palette, matched colours and the up direction."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib import image

from lrgseg.errors import OutputError
from lrgseg.evaluation import preview

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _scene(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    xyz = rng.random((n, 3)) * [1.0, 1.0, 0.01]  # a table...
    box = rng.random((n // 5, 3)) * 0.2 + [0.4, 0.4, 0.0]  # ...and a box standing on it
    labels = np.concatenate([np.zeros(n, int), np.ones(len(box), int)])
    return np.concatenate([xyz, box]), labels


def test_writes_a_valid_png(tmp_path):
    xyz, labels = _scene()
    pred = labels.copy()
    pred[::50] = -1
    out = preview.render_preview(xyz, pred, tmp_path / "p.png", title="scene")
    assert out.read_bytes()[:8] == PNG_SIGNATURE
    img = image.imread(out)
    assert img.ndim == 3 and img.shape[0] > 400 and img.shape[1] > 400
    assert img[..., :3].std() > 0.05  # something was drawn
    wide = preview.render_preview(xyz, pred, tmp_path / "g.png", gt=labels, max_points=1000)
    assert image.imread(wide).shape[1] > img.shape[1]  # ground truth drawn beside the prediction


def test_unwritable_path_is_an_output_error(tmp_path):
    xyz, labels = _scene(300)
    with pytest.raises(OutputError, match="output folder .* does not exist"):
        preview.render_preview(xyz, labels, tmp_path / "missing" / "p.png")


def test_palette_is_distinct_and_not_grey():
    colours = preview.palette(60)
    assert len(np.unique(np.round(colours, 3), axis=0)) == 60
    assert (np.ptp(colours[:18], axis=1) > 0.05).all()  # the tab20 greys (the -1 colour) are left out


def test_matched_predictions_share_the_ground_truth_colour():
    gt = np.array([5, 5, 5, 5, 9, 9, 9])
    pred = np.array([2, 2, 2, 7, 0, 0, 0])  # 2 matches gt 5 (IoU 3/4), 0 matches gt 9, 7 is unmatched
    gt_slot, pred_slot = preview._matched_slots(gt, pred)
    assert gt_slot == {5: 0, 9: 1}  # by descending size
    assert pred_slot == {2: 0, 0: 1}
    colours = preview._colours(pred, pred_slot)
    assert np.allclose(colours[0], preview.palette(3)[0]) and np.allclose(colours[3], preview.palette(3)[2])
    assert np.allclose(preview._colours(np.array([-1]))[0], preview.GREY)


def test_up_rotation_finds_the_table_of_a_camera_frame_scan():
    xyz, _ = _scene(4000)
    # A camera at the origin looking along +z down onto the table, 1 m away: in its frame the table
    # normal (world +z) is (0, -sin 60, -cos 60), towards the camera and image-up (-y).
    tilt = np.radians(120)
    rot = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    camera = (xyz - [0.5, 0.5, 0.0]) @ rot.T + [0.0, 0.0, 1.0]
    up = preview.up_rotation(camera) @ rot @ [0.0, 0.0, 1.0]
    assert up[2] > 0.99  # the table normal, pointing to the objects' side, becomes +z
    assert np.allclose(preview.up_rotation(xyz), np.eye(3))  # z-up data is left as it is


def test_points_on_a_line_or_a_pole_still_get_a_picture(tmp_path, recwarn):
    for name, xyz in (
        ("three", np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])),
        ("pole", np.c_[np.zeros(500), np.zeros(500), np.linspace(0, 5, 500)]),
    ):
        preview.render_preview(xyz, np.zeros(len(xyz), np.int32), tmp_path / f"{name}.png")
        assert (tmp_path / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    assert not [w for w in recwarn if "Tight layout" in str(w.message)]
