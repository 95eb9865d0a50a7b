"""Rendered images through the real OpenCV detectors, with ground truth."""

import jax
import numpy as np
import pytest
from shared_data import without_module

from jaxcal import vision
from jaxcal.lie import se3

cv2 = pytest.importorskip("cv2")

TGT = vision.charuco(7, 5, 0.036195, 0.018256)
# Half the real set's resolution keeps the rendering cheap; markers still span ~4 px per bit.
CAM = vision.Camera(
    np.array([[900.0, 0, 401.0], [0, 905.0, 298.0], [0, 0, 1]]), [-0.1, 0.1, 0.001, -0.001, 0.0]
)
SIZE = (800, 600)


@pytest.mark.parametrize(
    "target",
    [TGT, vision.chessboard(7, 9, 0.025), vision.circle_grid(5, 6, 0.03)],
    ids=["charuco", "chessboard", "circles"],
)
def test_detector_on_rendered_images_finds_true_corners(target):
    T = np.asarray(vision.views(jax.random.PRNGKey(1), 1, target, max_angle=0.4))
    imgs = vision.render_images(CAM, target, T, SIZE, key=jax.random.PRNGKey(2))
    assert imgs.shape == (1, 600, 800) and imgs.dtype == np.uint8
    obs = vision.detect(list(imgs), target)
    truth = np.asarray(CAM.project(T, target.points))
    m = np.asarray(obs.mask)
    assert m.sum() >= 0.8 * m.size, obs.report()
    err = np.linalg.norm(np.asarray(obs.pixels) - truth, axis=-1)[m]
    # OpenCV's sub-pixel corners (blur 0.7 px, noise 2 grey levels): a tenth of a pixel or so
    assert np.sqrt(np.mean(err**2)) < 0.25 and err.max() < 1.0, (
        np.sqrt(np.mean(err**2)),
        err.max(),
    )


def test_missing_detection_keeps_the_row():
    T = np.asarray(vision.views(jax.random.PRNGKey(1), 1, TGT, max_angle=0.4))
    blank = np.full((600, 800), 128, np.uint8)
    imgs = [vision.render_images(CAM, TGT, T, SIZE)[0], blank]
    obs = vision.detect(imgs, TGT)
    assert obs.pixels.shape == (2, 24, 2) and obs.counts[1] == 0 and "(none)" in obs.report()


def test_detect_errors(monkeypatch):
    with pytest.raises(TypeError, match="Target"):
        vision.detect([np.zeros((10, 10), np.uint8)], "charuco")
    with pytest.raises(ValueError, match="not a directory"):
        vision.detect("/nonexistent/images", TGT)
    without_module(monkeypatch, "cv2")
    with pytest.raises(ImportError, match=r"pip install jaxcal\[vision\]"):
        vision.detect([np.zeros((10, 10), np.uint8)], TGT)
    # the array core needs no OpenCV
    assert np.asarray(
        CAM.project(np.asarray(vision.views(jax.random.PRNGKey(1), 1, TGT)), TGT.points)
    ).shape == (1, 24, 2)


@pytest.mark.slow
def test_rendered_hand_eye_within_3_sigma():
    # detection in the loop: 20 rendered stations, reprojection ML with the true camera
    cell = vision.hand_eye_cell(
        jax.random.PRNGKey(7), 20, camera=CAM, image_size=SIZE, max_angle=0.4
    )
    imgs = vision.render_images(CAM, TGT, cell.T_cam_target, SIZE, key=jax.random.PRNGKey(8))
    obs = vision.detect(list(imgs), TGT)
    assert obs.counts.min() >= 12, obs.report()
    r = vision.reprojection_hand_eye(cell.T_base_gripper, obs.pixels, obs.mask, TGT.points, CAM)
    assert r.ok, r.status
    z = np.asarray(se3.local(r.X, cell.X)) / np.asarray(r.std[:6])
    assert np.all(np.abs(z) < 3), z
    assert float(r.rms_px) < 0.3
