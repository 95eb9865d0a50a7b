"""Issue 14, part 2: ``hand_eye``'s default accuracy on hard simulated data, held against
independent truths — the simulated ground truth, OpenCV's five methods and the Cramér–Rao bound of
the simulated noise (``jaxcal.study.hand_eye_crb``, computed from the true model).

Data (``jaxcal.study.hand_eye_cells``, 200 cells of 25 stations per setup, mm): camera noise
anisotropic in the camera frame (0.05 deg; 0.3 mm lateral, 0.9 mm along the optical axis) plus
robot noise 0.0005 rad / 0.3 mm (right perturbation, gripper frame). Targets, for eye-in-hand and
eye-to-hand alike:

- the default ``hand_eye(method="lm")``'s median ``X`` translation error <= 0.9x the best of
  jaxcal's five closed forms and cv2.calibrateHandEye's five methods on the same data;
- efficiency ratio <= 1.1: the RMS of each cell's tangent error whitened by that cell's bound
  (rotation and translation, all six dof);
- 1-sigma coverage of the reported covariance 0.60-0.76 per dof.

These are ``slow`` (``make test-slow``): the acceptance of ``hand_eye``'s models of anisotropic
and robot-side noise (issue 14, part 1), written against the targets before those landed; the
failure messages carry the measured numbers. The lm-to-baseline ratio of medians over 200 cells
moves by a few hundredths from one seed to the next, so a default within ~0.03 of 0.9 may pass on
one sample and fail on another. A control (isotropic camera-only noise, given to ``hand_eye`` as
``noise=``, a model that is exactly right) shows that the harness puts a correct model at the
bound. The fast test checks the harness's statistics on draws from known covariances.

Rotation is held to the bound (the efficiency ratio), not to 0.9x the best baseline: here the
closed forms' rotations are already close to the bound (errors drawn from the cells' own bounds
have a median rotation of 0.95-1.01x the best baseline's), so no unbiased estimator could meet a
0.9x rotation target; ``test_translation_target_is_attainable`` checks that the translation target
is within the bound's reach on these data, and the failure messages print both ratios.
"""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest
from opencv_protocol import CV_METHODS, cv_hand_eye

import jaxcal as jc
from jaxcal.lie import se3

CELLS, POSES = 200, 25
SETUPS = ("eye_in_hand", "eye_to_hand")
CLOSED_FORMS = ("tsai", "park", "horaud", "andreff", "daniilidis")
ISO_ROT, ISO_T = float(np.radians(0.05)), 0.5  # the control's isotropic camera noise


def _errors(X, X_true):
    """Tangent errors ``(M, 6)``, rotation angle (deg) and translation distance (mm), non-finite
    (failed) estimates as infinite errors."""
    X = np.asarray(X)
    e = np.asarray(jc.study.tangent_errors(X, X_true))
    ang, dist = (np.asarray(a) for a in se3.distance(X_true, X))
    bad = ~np.isfinite(e).all(-1) | ~np.isfinite(ang) | ~np.isfinite(dist)
    e = np.where(bad[:, None], np.inf, e)
    return e, np.where(bad, np.inf, np.degrees(ang)), np.where(bad, np.inf, dist)


def _lm(cells, **kwargs):
    r = jc.hand_eye(cells.T_base_gripper, cells.T_cam_target, setup=cells.setup, **kwargs)
    ok = np.asarray(r.status_code) == 0
    X = np.where(ok[:, None, None], np.asarray(r.X), np.nan)
    std = np.sqrt(np.diagonal(np.asarray(r.covariance), axis1=-2, axis2=-1)[:, :6])
    return X, std


@functools.cache
def _measure(setup: str, control: bool = False) -> dict:
    """Everything the tests read, for one setup: ``lm`` (errors, reported std), the medians of
    the ten baselines, and the cells' bounds."""
    if control:
        cam = np.diag([ISO_ROT**2] * 3 + [ISO_T**2] * 3)
        robot = np.zeros((6, 6))
    else:
        cam = jc.study.camera_noise_covariance(np.radians(0.05), 0.3, 3.0)
        robot = jc.study.robot_noise_covariance(0.0005, 0.3)
    key = jax.random.fold_in(jax.random.PRNGKey(1414), SETUPS.index(setup) + 2 * control)
    cells = jc.study.hand_eye_cells(
        key, CELLS, setup=setup, n_poses=POSES, camera_cov=cam, robot_cov=robot
    )
    crb = jc.study.cells_crb(cells)
    X_true = np.asarray(cells.X)
    # Estimates drawn from each cell's bound: the medians an efficient estimator would have.
    P = np.asarray(crb.covariance)
    z = np.random.default_rng(14).standard_normal((CELLS, 64, 6))
    X_bound = X_true[:, None] @ np.asarray(
        se3.exp(np.einsum("mij,mdj->mdi", np.linalg.cholesky(P), z))
    )
    ang_b, dist_b = se3.distance(X_true[:, None], X_bound)
    bound = (float(np.median(dist_b)), float(np.degrees(np.median(ang_b))))
    X_lm, std = _lm(cells, noise=(ISO_ROT, ISO_T)) if control else _lm(cells)
    e, ang, dist = _errors(X_lm, X_true)
    out = {"e": e, "std": std, "rot": ang, "trans": dist, "crb": P, "bound": bound}
    if control:
        return out
    base = {}
    for m in CLOSED_FORMS:
        r = jc.hand_eye(cells.T_base_gripper, cells.T_cam_target, setup=setup, method=m)
        X = np.where((np.asarray(r.status_code) == 0)[:, None, None], np.asarray(r.X), np.nan)
        base[f"jaxcal {m}"] = _errors(X, X_true)
    G, C = np.asarray(cells.T_base_gripper), np.asarray(cells.T_cam_target)
    for m in CV_METHODS:
        X = np.stack([cv_hand_eye(G[i], C[i], m, setup) for i in range(CELLS)])
        base[f"cv2 {m}"] = _errors(X, X_true)
    out["baselines"] = {
        k: (float(np.median(v[2])), float(np.median(v[1]))) for k, v in base.items()
    }
    return out


def _report(m: dict) -> str:
    eff, per = jc.study.efficiency_ratio(m["e"], m["crb"])
    cov = jc.study.coverage_per_dof(m["e"], m["std"])
    lines = [
        f"lm: median translation {np.median(m['trans']):.4f} mm, rotation "
        f"{np.median(m['rot']):.5f} deg; efficiency {eff:.3f} (per dof "
        + " ".join(f"{v:.2f}" for v in per)
        + "); coverage "
        + " ".join(f"{v:.3f}" for v in cov)
    ]
    lines.append(f"  {'bound (draws)':17s} {m['bound'][0]:.4f} mm {m['bound'][1]:.5f} deg")
    for k, (t, r) in m.get("baselines", {}).items():
        lines.append(f"  {k:17s} {t:.4f} mm {r:.5f} deg")
    return "\n".join(lines)


def _best(m: dict, idx: int) -> tuple[str, float]:
    """Name and median of the best baseline in translation (``idx`` 0) or rotation (1)."""
    return min(((k, v[idx]) for k, v in m["baselines"].items()), key=lambda kv: kv[1])


@pytest.mark.slow
@pytest.mark.parametrize("setup", SETUPS)
def test_default_lm_median_translation_error_below_best_baseline(setup):
    m = _measure(setup)
    best_name, best = _best(m, 0)
    lm = float(np.median(m["trans"]))
    rot = float(np.median(m["rot"])) / _best(m, 1)[1]
    assert lm <= 0.9 * best, (
        f"{setup}: lm median translation {lm:.4f} mm = {lm / best:.3f}x the best baseline "
        f"({best_name} {best:.4f} mm); target <= 0.9x (rotation: {rot:.3f}x)\n{_report(m)}"
    )


@pytest.mark.slow
@pytest.mark.parametrize("setup", SETUPS)
def test_translation_target_is_attainable(setup):
    """The harness: errors drawn from the cells' own bounds meet the 0.9x translation target, so
    the target asks for efficiency, not for the impossible."""
    m = _measure(setup)
    best_name, best = _best(m, 0)
    assert m["bound"][0] <= 0.9 * best, _report(m)


@pytest.mark.slow
@pytest.mark.parametrize("setup", SETUPS)
def test_default_lm_errors_at_the_bound(setup):
    m = _measure(setup)
    eff, _ = jc.study.efficiency_ratio(m["e"], m["crb"])
    assert eff <= 1.1, f"{setup}: efficiency ratio {eff:.3f}, target <= 1.1\n{_report(m)}"


@pytest.mark.slow
@pytest.mark.parametrize("setup", SETUPS)
def test_default_lm_one_sigma_coverage(setup):
    m = _measure(setup)
    cov = jc.study.coverage_per_dof(m["e"], m["std"])
    assert ((cov >= 0.60) & (cov <= 0.76)).all(), (
        f"{setup}: coverage per dof {np.round(cov, 3)}, target 0.60-0.76\n{_report(m)}"
    )


@pytest.mark.slow
@pytest.mark.parametrize("setup", SETUPS)
def test_control_isotropic_known_noise_is_at_the_bound(setup):
    """The harness itself: where ``hand_eye``'s model is the simulated noise (isotropic, camera
    only, given as ``noise=``), its errors sit at the bound and its 1-sigma covers."""
    m = _measure(setup, control=True)
    eff, _ = jc.study.efficiency_ratio(m["e"], m["crb"])
    cov = jc.study.coverage_per_dof(m["e"], m["std"])
    # 200 cells: the ratio's sampling sd is about 0.02, a coverage's about 0.033.
    assert 0.92 <= eff <= 1.08, _report(m)
    assert ((cov >= 0.58) & (cov <= 0.78)).all(), _report(m)


def test_statistics_on_draws_from_known_covariances():
    """``efficiency_ratio`` and ``coverage_per_dof`` on errors drawn from known per-cell
    covariances: 1.0 and 0.683 at the bound, the scale factor and less coverage beyond it."""
    rng = np.random.default_rng(7)
    m = 4000
    A = rng.standard_normal((m, 6, 6)) * np.r_[[1e-3] * 3, [0.3] * 3][:, None]
    P = A @ np.swapaxes(A, -1, -2) + np.diag([1e-7] * 3 + [0.01] * 3)  # correlated, mixed units
    e = np.einsum("mij,mj->mi", np.linalg.cholesky(P), rng.standard_normal((m, 6)))
    std = np.sqrt(np.diagonal(P, axis1=-2, axis2=-1))
    eff, per = jc.study.efficiency_ratio(e, P)
    assert abs(eff - 1.0) < 0.03 and np.all(np.abs(per - 1.0) < 0.05)  # sd 0.006, 0.011
    eff2, per2 = jc.study.efficiency_ratio(1.3 * e, P)
    np.testing.assert_allclose([eff2, *per2], 1.3 * np.r_[eff, per], rtol=1e-12)
    cov = jc.study.coverage_per_dof(e, std)
    assert np.all(np.abs(cov - 0.6827) < 0.03), cov  # binomial sd 0.0074
    assert np.all(jc.study.coverage_per_dof(e, 0.7 * std) < 0.55)  # 2 Phi(0.7) - 1 = 0.516
    # A failed cell (non-finite estimate) is an infinite error and never covered.
    e_bad = e.copy()
    e_bad[0] = np.nan
    assert jc.study.efficiency_ratio(e_bad, P)[0] == np.inf
    assert np.all(jc.study.coverage_per_dof(e_bad, std) <= cov)
