"""jaxcal.vision.reprojection_hand_eye: exact recovery, accuracy vs the pose-based form,
coverage."""

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shared_data import needs, shared_data

import jaxcal as jc
from jaxcal import vision
from jaxcal.lie import se3
from jaxcal.vision._handeye import target_pose

cv2 = pytest.importorskip("cv2")

TGT = vision.charuco(7, 5, 0.036195, 0.018256)
CAM = vision.default_camera()
PTS = np.asarray(TGT.points)
N = 20


def _errors(Xh, X):
    dR, dt = se3.distance(Xh, X)
    return np.degrees(np.asarray(dR)), 1000 * np.asarray(dt)


# the fast comparison's cells (and tests/test_vision.py's views); the noise-free tests take cells
# of the same batch
N_CELLS = 24


@pytest.fixture(scope="module")
def exact_cells():
    # one compiled simulator call (noise is an argument, not a recompilation)
    return vision.hand_eye_cell(jax.random.PRNGKey(3), N, noise_px=0.0, shape=(N_CELLS,))


def _cell(cells, b, setup):
    cell = jax.tree_util.tree_map(lambda a: a[b], cells)
    if setup == "eye_to_hand":  # G = inv(T_base_gripper) there: the same G X C = Y, X = T_base_cam
        cell = cell._replace(T_base_gripper=se3.inverse(cell.T_base_gripper))
    return cell


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_noise_free_recovers_X_Y(exact_cells, setup):
    cell = _cell(exact_cells, 0, setup)
    r = vision.reprojection_hand_eye(
        cell.T_base_gripper, cell.pixels, cell.mask, PTS, CAM, setup=setup
    )
    assert r.ok, r.status
    np.testing.assert_allclose(np.asarray(r.X), np.asarray(cell.X), atol=1e-8)
    np.testing.assert_allclose(np.asarray(r.Y), np.asarray(cell.Y), atol=1e-8)
    assert float(r.rms_px) < 1e-8 and r.covariance.shape == (12, 12)
    assert ("T_base_cam" if setup == "eye_to_hand" else "T_gripper_cam") in r.summary()
    assert "rank(J^T J): 12 of 12" in r.summary() and np.isfinite(float(r.condition))


def test_noise_free_recovers_intrinsics_with_refine(exact_cells):
    cell = _cell(exact_cells, 1, "eye_to_hand")
    p = np.asarray(CAM.params) * np.array([1.01, 0.99, 1.01, 0.99, 0.8, 0.8, 0.5, 0.5, 0.8])
    cam0 = vision.Camera.from_params(p)
    r = vision.reprojection_hand_eye(
        cell.T_base_gripper,
        cell.pixels,
        cell.mask,
        PTS,
        cam0,
        setup="eye_to_hand",
        refine_intrinsics=True,
    )
    assert r.ok, r.status
    np.testing.assert_allclose(np.asarray(r.X), np.asarray(cell.X), atol=1e-8)
    np.testing.assert_allclose(np.asarray(r.Y), np.asarray(cell.Y), atol=1e-8)
    rel = np.abs(np.asarray(r.camera.params) - np.asarray(CAM.params)) / np.maximum(
        np.abs(CAM.params), 1.0
    )
    assert rel.max() < 1e-8, rel
    assert r.covariance.shape == (21, 21) and "k3" in r.summary()
    assert "rank(J^T J): 21 of 21" in r.summary()
    # Under jit (traced only here, not compiled): the intrinsics' covariance indices once came
    # from a traced array (TracerArrayConversionError).
    out = jax.eval_shape(
        jax.jit(
            lambda G, px, m: (
                vision.reprojection_hand_eye(
                    G, px, m, PTS, cam0, setup="eye_to_hand", refine_intrinsics=True
                ).covariance
            )
        ),
        cell.T_base_gripper,
        cell.pixels,
        cell.mask,
    )
    assert out.shape == (21, 21)


def _pnp_opencv(pixels, mask):
    K, d = np.asarray(CAM.K), np.asarray(CAM.params)[4:]
    C = np.zeros(pixels.shape[:-2] + (4, 4))
    for idx in np.ndindex(*pixels.shape[:-2]):
        m = mask[idx]
        _, rv, tv = cv2.solvePnP(PTS[m], pixels[idx][m], K, d, flags=cv2.SOLVEPNP_ITERATIVE)
        C[idx] = np.asarray(se3.from_rt(cv2.Rodrigues(rv)[0], tv.ravel()))
    return C


_batched = jax.jit(
    jax.vmap(
        lambda T, px, m, X0, Y0: vision.reprojection_hand_eye(T, px, m, PTS, CAM, X0=X0, Y0=Y0)
    )
)


def _compare(n_cells, seed, batched):
    """Median X errors of reprojection ML over pose-based ML on OpenCV's PnP poses of the same
    corners, and the 1-sigma coverage of the reprojection covariance (0.3 px, 20 stations)."""
    cells = vision.hand_eye_cell(jax.random.PRNGKey(seed), N, noise_px=0.3, shape=(n_cells,))
    # (n_cells == N_CELLS reuses the compiled simulator of the exact cells)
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
            r = vision.reprojection_hand_eye(
                T[b], px[b], m[b], PTS, CAM, X0=pose_X[-1], Y0=target_pose(pose_X[-1], T[b], C[b])
            )
            rep_X.append(r.X), rep_std.append(r.std), ok.append(r.ok)
        pose_X, rep_X, rep_std = (jnp.stack(a) for a in (pose_X, rep_X, rep_std))
    assert np.all(np.asarray(ok))
    er, et = _errors(rep_X, cells.X)
    pr, pt = _errors(pose_X, cells.X)
    z = np.asarray(jax.vmap(se3.local)(rep_X, cells.X)) / np.asarray(rep_std[:, :6])
    return np.median(er) / np.median(pr), np.median(et) / np.median(pt), np.mean(np.abs(z) < 1)


def test_reprojection_beats_pose_based_and_covers():
    # 24 cells (the 200-cell version is marked slow)
    ratio_rot, ratio_trans, coverage = _compare(N_CELLS, 10, batched=False)
    assert ratio_rot <= 0.7 and ratio_trans <= 0.7, (ratio_rot, ratio_trans)
    assert 0.5 <= coverage <= 0.85, coverage


@pytest.mark.slow
def test_reprojection_beats_pose_based_and_covers_200():
    ratio_rot, ratio_trans, coverage = _compare(200, 11, batched=True)
    assert ratio_rot <= 0.7 and ratio_trans <= 0.7, (ratio_rot, ratio_trans)
    assert 0.60 <= coverage <= 0.76, coverage


def test_masked_corners_and_bad_input(exact_cells):
    # starts near the truth, partial views, NaN where not observed
    cell = _cell(exact_cells, 2, "eye_in_hand")
    mask = np.asarray(cell.mask).copy()
    mask[::3, ::2] = False  # partial views are fine
    px = np.where(
        mask[..., None], np.asarray(cell.pixels), np.nan
    )  # NaN where not observed is fine
    r = vision.reprojection_hand_eye(
        cell.T_base_gripper,
        px,
        mask,
        PTS,
        CAM,
        X0=cell.X @ se3.exp(jnp.array([0.01, -0.02, 0.01, 0.005, 0.0, -0.003])),
        Y0=cell.Y,
    )
    np.testing.assert_allclose(np.asarray(r.X), np.asarray(cell.X), atol=1e-8)
    assert list(np.asarray(r.num_corners)[:2]) == [12, 24]
    T = cell.T_base_gripper
    with pytest.raises(ValueError, match="setup"):
        vision.reprojection_hand_eye(T, cell.pixels, cell.mask, PTS, CAM, setup="eye_on_hand")
    with pytest.raises(TypeError, match="camera"):
        vision.reprojection_hand_eye(T, cell.pixels, cell.mask, PTS, np.eye(3))
    with pytest.raises(ValueError, match="one pose per image"):
        vision.reprojection_hand_eye(T[:-1], cell.pixels, cell.mask, PTS, CAM)
    with pytest.raises(ValueError, match="both X0 and Y0"):
        vision.reprojection_hand_eye(T, cell.pixels, cell.mask, PTS, CAM, X0=cell.X)
    with pytest.raises(ValueError, match="NaN or infinity where mask is True"):
        vision.reprojection_hand_eye(T, px, np.asarray(cell.mask), PTS, CAM)


# --- the real eye-to-hand ChArUco set ----------------------------------------------------------
DATA = shared_data("rct_charuco")
needs_data = needs(DATA, "real ChArUco set")


def _bench():
    spec = importlib.util.spec_from_file_location(
        "bench_vision", Path(__file__).resolve().parents[1] / "bench" / "bench_vision.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@needs_data
@pytest.mark.slow
def test_real_set_reprojection_beats_pose_based():
    ds = vision.load_rct_charuco(DATA)
    assert ds.T_base_wrist.shape == (16, 4, 4) and ds.K_nominal[0, 0] == 1400.0
    obs = vision.detect(ds.images, TGT)
    keep = obs.counts >= 6
    T, px, m = ds.T_base_wrist[keep], np.asarray(obs.pixels)[keep], np.asarray(obs.mask)[keep]
    c = jc.calibrate_camera(px, m, PTS, obs.image_size)
    Xb = jc.hand_eye(T, c.T_cam_target, setup="eye_to_hand", method="lm").X
    Yb = target_pose(Xb, T, c.T_cam_target, "eye_to_hand")
    r = vision.reprojection_hand_eye(T, px, m, PTS, c.camera, setup="eye_to_hand")  # its own start
    assert r.ok, r.status
    b = _bench()
    rms_pose = b.rms(c.camera, Xb, Yb, T, px, m)[0]
    assert float(r.rms_px) < 0.7 * rms_pose, (float(r.rms_px), rms_pose)
    np.testing.assert_allclose(b.rms(r.camera, r.X, r.Y, T, px, m)[0], float(r.rms_px), rtol=1e-9)
    # README: OpenCV PARK puts the camera at (-0.031, 1.269, 0.279) m, the set's guess (-0.020,
    # 1.278, 0.284)
    assert np.linalg.norm(np.asarray(r.X)[:3, 3] - [-0.020, 1.278, 0.284]) < 0.02
    assert np.all(
        np.asarray(r.std)[:12] < np.array([1e-3] * 3 + [1e-3] * 3 + [2e-3] * 3 + [1e-3] * 3)
    )


@needs_data
@pytest.mark.slow
def test_real_set_leave_one_out_table(capsys):
    # the acceptance table: (c) and (d) beat (a) and (b) on the held-out corners
    b = _bench()
    ds = vision.load_rct_charuco(DATA)
    obs = vision.detect(ds.images, TGT)
    keep = obs.counts >= 6
    T, px, m = ds.T_base_wrist[keep], np.asarray(obs.pixels)[keep], np.asarray(obs.mask)[keep]
    held = {k: [] for k in "abcd"}
    for k in range(len(T)):
        tr = np.arange(len(T)) != k
        f, _, _ = b.fit_jaxcal(T[tr], px[tr], m[tr], obs.image_size)
        f["a"] = b.fit_opencv(T[tr], px[tr], m[tr], obs.image_size)[:3]
        for key in "abcd":
            held[key].append(b.rms(*f[key], T[k : k + 1], px[k : k + 1], m[k : k + 1])[1])
    e = {k: np.sqrt(np.mean(np.concatenate(v))) for k, v in held.items()}
    assert max(e["c"], e["d"]) < min(e["a"], e["b"]), e


@pytest.mark.slow
def test_gradient_of_X_wrt_pixels_matches_central_differences():
    cell = vision.hand_eye_cell(jax.random.PRNGKey(9), N, noise_px=0.3)
    T, m = cell.T_base_gripper, cell.mask
    X0, Y0 = cell.X, cell.Y  # the same start for every call: the derivative of one solve

    def f(px):
        r = vision.reprojection_hand_eye(T, px, m, PTS, CAM, X0=X0, Y0=Y0)
        return se3.log(r.X)[jnp.array([0, 4])]  # one rotation and one translation coordinate

    g = jax.jit(jax.jacrev(f))(cell.pixels)
    h = 1e-3
    for idx in [(0, 0, 0), (7, 13, 1), (19, 23, 0)]:
        e = jnp.zeros_like(cell.pixels).at[idx].set(h)
        fd = (f(cell.pixels + e) - f(cell.pixels - e)) / (2 * h)
        # measured: 3e-4 relative (the driver's implicit adjoint at a 0.3 px-noise optimum)
        np.testing.assert_allclose(
            np.asarray(g[(slice(None),) + idx]), np.asarray(fd), rtol=2e-3, atol=1e-10
        )
