"""jaxcal.vision.reprojection_hand_eye: exact recovery, accuracy vs the pose-based form, coverage."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal import vision as V
from jaxcal.lie import se3
from jaxcal.vision._handeye import target_pose

cv2 = pytest.importorskip("cv2")

TGT = V.charuco(7, 5, 0.036195, 0.018256)
CAM = V.default_camera()
PTS = np.asarray(TGT.points)
N = 20


def _errors(Xh, X):
    dR, dt = se3.distance(Xh, X)
    return np.degrees(np.asarray(dR)), 1000 * np.asarray(dt)


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_noise_free_recovers_X_Y(setup):
    cell = V.hand_eye_cell(jax.random.PRNGKey(3), N, setup=setup)
    r = V.reprojection_hand_eye(cell.T_base_gripper, cell.pixels, cell.mask, PTS, CAM, setup=setup)
    assert r.ok, r.status
    np.testing.assert_allclose(np.asarray(r.X), np.asarray(cell.X), atol=1e-8)
    np.testing.assert_allclose(np.asarray(r.Y), np.asarray(cell.Y), atol=1e-8)
    assert float(r.rms_px) < 1e-8 and r.covariance.shape == (12, 12)
    assert ("T_base_cam" if setup == "eye_to_hand" else "T_gripper_cam") in r.summary()


def test_noise_free_recovers_intrinsics_with_refine():
    cell = V.hand_eye_cell(jax.random.PRNGKey(4), N, setup="eye_to_hand")
    p = np.asarray(CAM.params) * np.array([1.01, 0.99, 1.01, 0.99, 0.8, 0.8, 0.5, 0.5, 0.8])
    cam0 = V.Camera.from_params(p)
    r = V.reprojection_hand_eye(cell.T_base_gripper, cell.pixels, cell.mask, PTS, cam0,
                                setup="eye_to_hand", refine_intrinsics=True)
    assert r.ok, r.status
    np.testing.assert_allclose(np.asarray(r.X), np.asarray(cell.X), atol=1e-8)
    np.testing.assert_allclose(np.asarray(r.Y), np.asarray(cell.Y), atol=1e-8)
    rel = np.abs(np.asarray(r.camera.params) - np.asarray(CAM.params)) / np.maximum(np.abs(CAM.params), 1.0)
    assert rel.max() < 1e-8, rel
    assert r.covariance.shape == (21, 21) and "k3" in r.summary()


def _pnp_opencv(pixels, mask):
    K, d = np.asarray(CAM.K), np.asarray(CAM.params)[4:]
    C = np.zeros(pixels.shape[:-2] + (4, 4))
    for idx in np.ndindex(*pixels.shape[:-2]):
        m = mask[idx]
        _, rv, tv = cv2.solvePnP(PTS[m], pixels[idx][m], K, d, flags=cv2.SOLVEPNP_ITERATIVE)
        C[idx] = np.asarray(se3.from_rt(cv2.Rodrigues(rv)[0], tv.ravel()))
    return C


_batched = jax.jit(jax.vmap(
    lambda T, px, m, X0, Y0: V.reprojection_hand_eye(T, px, m, PTS, CAM, X0=X0, Y0=Y0)))


def _compare(n_cells, seed, batched):
    """Median X errors of reprojection ML over pose-based ML on OpenCV's PnP poses of the same
    corners, and the 1-sigma coverage of the reprojection covariance (0.3 px, 20 stations)."""
    cells = V.hand_eye_cell(jax.random.PRNGKey(seed), N, noise_px=0.3, shape=(n_cells,))
    px, m = np.asarray(cells.pixels), np.asarray(cells.mask)
    T = np.asarray(cells.T_base_gripper)
    C = _pnp_opencv(px, m)
    if batched:  # one vmapped call for all cells
        pose_X = jc.hand_eye(T, C, method="lm").X
        rep = _batched(T, px, m, pose_X, target_pose(pose_X, T, C))
        rep_X, rep_std, ok = rep.X, rep.std, rep.ok
    else:  # cell by cell: reuses the single-problem compilations of the tests above
        pose_X, rep_X, rep_std, ok = [], [], [], []
        for b in range(n_cells):
            pose_X.append(jc.hand_eye(T[b], C[b], method="lm").X)
            r = V.reprojection_hand_eye(T[b], px[b], m[b], PTS, CAM, X0=pose_X[-1],
                                        Y0=target_pose(pose_X[-1], T[b], C[b]))
            rep_X.append(r.X), rep_std.append(r.std), ok.append(r.ok)
        pose_X, rep_X, rep_std = (jnp.stack(a) for a in (pose_X, rep_X, rep_std))
    assert np.all(np.asarray(ok))
    er, et = _errors(rep_X, cells.X)
    pr, pt = _errors(pose_X, cells.X)
    z = np.asarray(jax.vmap(se3.local)(rep_X, cells.X)) / np.asarray(rep_std[:, :6])
    return np.median(er) / np.median(pr), np.median(et) / np.median(pt), np.mean(np.abs(z) < 1)


def test_reprojection_beats_pose_based_and_covers():
    # 30 cells (the 200-cell version is marked slow)
    ratio_rot, ratio_trans, coverage = _compare(30, 10, batched=False)
    assert ratio_rot <= 0.7 and ratio_trans <= 0.7, (ratio_rot, ratio_trans)
    assert 0.5 <= coverage <= 0.85, coverage


@pytest.mark.slow
def test_reprojection_beats_pose_based_and_covers_200():
    ratio_rot, ratio_trans, coverage = _compare(200, 11, batched=True)
    assert ratio_rot <= 0.7 and ratio_trans <= 0.7, (ratio_rot, ratio_trans)
    assert 0.60 <= coverage <= 0.76, coverage


def test_masked_corners_and_bad_input():
    # starts near the truth, partial views, NaN where not observed
    cell = V.hand_eye_cell(jax.random.PRNGKey(5), N)
    mask = np.asarray(cell.mask).copy()
    mask[::3, ::2] = False  # partial views are fine
    px = np.where(mask[..., None], np.asarray(cell.pixels), np.nan)  # NaN where not observed is fine
    r = V.reprojection_hand_eye(cell.T_base_gripper, px, mask, PTS, CAM, X0=cell.X @ se3.exp(
        jnp.array([0.01, -0.02, 0.01, 0.005, 0.0, -0.003])), Y0=cell.Y)
    np.testing.assert_allclose(np.asarray(r.X), np.asarray(cell.X), atol=1e-8)
    assert list(np.asarray(r.num_corners)[:2]) == [12, 24]
    T = cell.T_base_gripper
    with pytest.raises(ValueError, match="setup"):
        V.reprojection_hand_eye(T, cell.pixels, cell.mask, PTS, CAM, setup="eye_on_hand")
    with pytest.raises(TypeError, match="camera"):
        V.reprojection_hand_eye(T, cell.pixels, cell.mask, PTS, np.eye(3))
    with pytest.raises(ValueError, match="one pose per image"):
        V.reprojection_hand_eye(T[:-1], cell.pixels, cell.mask, PTS, CAM)
    with pytest.raises(ValueError, match="both X0 and Y0"):
        V.reprojection_hand_eye(T, cell.pixels, cell.mask, PTS, CAM, X0=cell.X)
    with pytest.raises(ValueError, match="NaN or infinity where mask is True"):
        V.reprojection_hand_eye(T, px, np.asarray(cell.mask), PTS, CAM)
