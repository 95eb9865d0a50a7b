"""jaxcal.vision: targets, camera projection (vs OpenCV), camera calibration (vs OpenCV)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shared_data import needs, shared_data

from jaxcal import vision
from jaxcal.lie import se3

cv2 = pytest.importorskip("cv2")

DATA = shared_data("rct_charuco")
needs_data = needs(DATA, "real ChArUco set")

TGT = vision.charuco(7, 5, 0.036195, 0.018256, "DICT_6X6_250")
CAM = vision.default_camera()
N_IMG = 15  # the real set's usable images: the synthetic test reuses the same compiled solve


def _cv_camera(cam):
    p = np.asarray(cam.params)
    return np.asarray(cam.K), p[4:]


# --- targets ---------------------------------------------------------------------------------
def test_charuco_points_match_opencv_board():
    board = cv2.aruco.CharucoBoard(
        (5, 7), 0.036195, 0.018256, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250)
    )
    np.testing.assert_allclose(TGT.points, np.asarray(board.getChessboardCorners()), atol=1e-7)
    assert TGT.num_points == 24


def test_parse_target_and_bad_targets():
    t = vision.parse_target("charuco:7x5:36.195:18.256:DICT_6X6_250")
    assert t.kind == "charuco" and t.rows == 7 and t.cols == 5 and t.square == 36.195
    assert vision.parse_target("chessboard:8x6:25").num_points == 35
    g = vision.parse_target("circles:4x11:20:asymmetric")
    assert g.asymmetric and g.num_points == 44 and g.pattern_size == (11, 4)
    with pytest.raises(ValueError, match="target spec"):
        vision.parse_target("charuco:7x5:36")
    with pytest.raises(ValueError, match="marker"):
        vision.charuco(7, 5, 0.03, 0.04)
    with pytest.raises(ValueError, match="rows"):
        vision.chessboard(1, 5, 0.03)


# --- camera ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def poses():
    # 15 stations of a simulated cell: the same compiled simulator as tests/test_vision_handeye.py's
    cells = vision.hand_eye_cell(jax.random.PRNGKey(3), 20, noise_px=0.0, shape=(24,))
    return np.asarray(cells.T_cam_target[5, :N_IMG])


def test_projection_matches_opencv(poses):
    K, d = _cv_camera(CAM)
    got = np.asarray(CAM.project(poses, TGT.points))
    assert got.shape == (N_IMG, 24, 2)
    for T, g in zip(poses, got, strict=False):
        rv, _ = cv2.Rodrigues(T[:3, :3])
        ref, _ = cv2.projectPoints(np.asarray(TGT.points), rv, T[:3, 3], K, d)
        np.testing.assert_allclose(g, ref[:, 0], atol=1e-9)
    # float32 input is accepted and projects the same to float32 precision
    g32 = CAM.project(poses[0].astype(np.float32), TGT.points.astype(np.float32))
    np.testing.assert_allclose(np.asarray(g32), got[0], atol=1e-3)


def test_jacobian_vs_opencv_and_manifold_differences(poses):
    T = poses[3]
    J_pose, J_par = CAM.jacobian(T, TGT.points)
    assert J_pose.shape == (24, 2, 6) and J_par.shape == (24, 2, 9)
    K, d = _cv_camera(CAM)
    rv, _ = cv2.Rodrigues(T[:3, :3])
    _, jac = cv2.projectPoints(np.asarray(TGT.points), rv, T[:3, 3], K, d)
    # OpenCV columns: rvec(3), tvec(3), fx fy, cx cy, k1 k2 p1 p2 k3 (same order as PARAM_NAMES)
    np.testing.assert_allclose(np.asarray(J_par).reshape(48, 9), jac[:, 6:15], rtol=1e-7, atol=1e-7)
    h = 1e-6
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        fd = (
            CAM.project(T @ se3.exp(e), TGT.points) - CAM.project(T @ se3.exp(-e), TGT.points)
        ) / (2 * h)
        np.testing.assert_allclose(np.asarray(J_pose[..., k]), np.asarray(fd), rtol=1e-6, atol=1e-5)


def test_normalize_inverts_distortion(poses):
    px = CAM.project(poses[:2], TGT.points)
    p_cam = jnp.einsum("nij,pj->npi", poses[:2, :3, :3], TGT.points) + poses[:2, None, :3, 3]
    np.testing.assert_allclose(
        np.asarray(CAM.normalize(px)), np.asarray(p_cam[..., :2] / p_cam[..., 2:]), atol=1e-10
    )


def test_camera_bad_input():
    with pytest.raises(ValueError, match="K must have shape"):
        vision.Camera(np.eye(2))
    with pytest.raises(ValueError, match="no skew"):
        vision.Camera([[1000.0, 3.0, 5.0], [0, 1000.0, 5.0], [0, 0, 1]])
    with pytest.raises(ValueError, match="dist"):
        vision.Camera(np.asarray(CAM.K), np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        vision.Camera(np.asarray(CAM.K), [np.nan, 0, 0, 0, 0])


def test_homography_pnp_exact_without_noise(poses):
    px = CAM.project(poses, TGT.points)
    mask = np.ones((N_IMG, 24), bool)
    mask[0, ::2] = False  # 12 corners in two staggered rows
    r = vision.solve_pnp(px, mask, TGT.points, CAM, refine=False)
    np.testing.assert_allclose(np.asarray(r.T_cam_target), poses, atol=1e-8)
    assert np.all(np.asarray(r.rms_px) < 1e-6)
    assert list(np.asarray(r.num_corners)[:2]) == [12, 24]
    # Checked at the boundary (it returned NaN poses with only a status code, or a broadcasting
    # error): too few corners, NaN where seen, points of the wrong shape.
    few = np.ones((N_IMG, 24), bool)
    few[1, 3:] = False
    with pytest.raises(ValueError, match="image 1 has 3 observed corners, needs at least 4"):
        vision.solve_pnp(px, few, TGT.points, CAM)
    bad = np.array(px)
    bad[2, 5, 0] = np.nan
    with pytest.raises(ValueError, match="NaN or infinity where mask is True"):
        vision.solve_pnp(bad, mask, TGT.points, CAM)
    with pytest.raises(ValueError, match="points must have shape"):
        vision.solve_pnp(px, mask, TGT.points[:10], CAM)


# --- calibrate_camera --------------------------------------------------------------------------
def _opencv_calibrate(pixels, mask, image_size):
    objp = [np.asarray(TGT.points, np.float64)[m] for m in np.asarray(mask)]
    imgp = [
        np.asarray(p, np.float64)[m]
        for p, m in zip(np.asarray(pixels), np.asarray(mask), strict=False)
    ]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    rms, K, d, rv, tv = cv2.calibrateCamera(objp, imgp, image_size, None, None, criteria=crit)
    return rms, vision.Camera(K, d.ravel()), rv, tv


def test_calibrate_camera_noise_free_matches_opencv_and_truth(poses):
    pixels, mask = vision.simulate_corners(jax.random.PRNGKey(1), CAM, TGT.points, poses)
    c = vision.calibrate_camera(pixels, mask, TGT.points, (1600, 1200))
    assert c.ok, c.status
    assert float(c.rms_px) < 1e-8
    np.testing.assert_allclose(
        np.asarray(c.camera.params), np.asarray(CAM.params), rtol=1e-8, atol=1e-8
    )
    np.testing.assert_allclose(np.asarray(c.T_cam_target), poses, atol=1e-9)
    # OpenCV on the same corners: both models reproject within 1e-6 px of each other, over the
    # corners (each with its own poses) and over a grid of rays off the target.
    rms, cam_cv, rv, tv = _opencv_calibrate(pixels, mask, (1600, 1200))
    assert rms < 1e-6
    for i in range(N_IMG):
        K, d = _cv_camera(cam_cv)
        ref_i, _ = cv2.projectPoints(np.asarray(TGT.points), rv[i], tv[i], K, d)
        got_i = np.asarray(c.camera.project(c.T_cam_target[i], TGT.points))
        np.testing.assert_allclose(got_i, ref_i[:, 0], atol=1e-6)
    grid = jnp.stack(
        jnp.meshgrid(jnp.linspace(-0.4, 0.4, 9), jnp.linspace(-0.3, 0.3, 7)), -1
    ).reshape(-1, 2)
    p_cam = jnp.concatenate([grid, jnp.ones((grid.shape[0], 1))], -1)
    ref = np.asarray(c.camera.project_camera_points(p_cam))
    got = np.asarray(cam_cv.project_camera_points(p_cam))
    np.testing.assert_allclose(got, ref, atol=1e-6)


def test_calibrate_camera_covariance_with_noise(poses):
    # 0.3 px noise: the 1-sigma from the covariance matches the scatter of 1 fit's error (z-score)
    pixels, mask = vision.simulate_corners(jax.random.PRNGKey(2), CAM, TGT.points, poses, 0.3)
    c = vision.calibrate_camera(pixels, mask, TGT.points, (1600, 1200))
    assert c.ok
    z = (np.asarray(c.camera.params) - np.asarray(CAM.params)) / np.asarray(c.std)
    assert np.all(np.abs(z) < 4.5), z
    assert 0.25 < float(c.rms_px) / np.sqrt(2) < 0.35  # per-coordinate noise recovered
    np.testing.assert_allclose(np.sqrt(float(c.noise_variance)), 0.3, rtol=0.15)
    rms, _, _, _ = _opencv_calibrate(pixels, mask, (1600, 1200))
    assert float(c.rms_px) <= rms + 1e-6
    p = 9 + 6 * N_IMG  # intrinsics and every image's pose
    assert c.statistics.rank == p and f"rank(J^T J): {p} of {p}" in c.summary()


def test_calibrate_camera_bad_input(poses):
    pixels, mask = vision.simulate_corners(jax.random.PRNGKey(1), CAM, TGT.points, poses[:3])
    with pytest.raises(ValueError, match="pixels must have shape"):
        vision.calibrate_camera(pixels[..., :1], mask, TGT.points, (1600, 1200))
    with pytest.raises(ValueError, match="mask must have shape"):
        vision.calibrate_camera(pixels, mask[:, :3], TGT.points, (1600, 1200))
    bad = np.asarray(pixels).copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(
        ValueError, match=r"NaN or infinity where mask is True \(first at \(1, 2\)\)"
    ):
        vision.calibrate_camera(bad, mask, TGT.points, (1600, 1200))
    few = np.asarray(mask).copy()
    few[2, 3:] = False
    with pytest.raises(ValueError, match="image 2 has 3 observed corners"):
        vision.calibrate_camera(pixels, few, TGT.points, (1600, 1200))
    with pytest.raises(ValueError, match="fixed names"):
        vision.calibrate_camera(pixels, mask, TGT.points, (1600, 1200), fixed=("k4",))
    with pytest.raises(ValueError, match="image_size"):
        vision.calibrate_camera(pixels, mask, TGT.points, (1600,))


# --- real data -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def real_obs():
    if not DATA.is_dir():
        pytest.skip(f"real ChArUco set not found ({DATA})")
    return vision.detect(DATA / "images", TGT)


@needs_data
def test_detect_real_charuco(real_obs):
    counts = real_obs.counts
    assert len(counts) == 16 and real_obs.image_size == (1600, 1200)
    assert counts[2] == 4 and counts.max() == 24 and counts.min() >= 4  # README: 4-24 corners
    assert "2.png: 4/24" in real_obs.report()


@needs_data
def test_calibrate_camera_real_within_opencv_rms(real_obs):
    obs = real_obs.select(real_obs.counts >= 6)
    assert len(obs.names) == N_IMG
    c = vision.calibrate_camera(obs.pixels, obs.mask, TGT.points, obs.image_size)
    rms_cv, cam_cv, _, _ = _opencv_calibrate(
        np.asarray(obs.pixels), np.asarray(obs.mask), obs.image_size
    )
    assert c.ok, c.status
    assert float(c.rms_px) <= rms_cv + 1e-6, (float(c.rms_px), rms_cv)
    # same optimum: intrinsics agree within a small fraction of their 1-sigma
    dz = (np.asarray(c.camera.params) - np.asarray(cam_cv.params)) / np.asarray(c.std)
    assert np.all(np.abs(dz) < 0.05), dz
    assert np.all(np.isfinite(np.asarray(c.std))) and "fx" in c.summary()
