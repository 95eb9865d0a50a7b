"""Closed-form AX=XB solvers against OpenCV and ground truth, on OpenCV's own test protocol, its
regression poses for issue 24871, eye-to-hand, and the sign / 180-degree / zero-translation / unit
pitfalls listed in docs/handeye.md."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from opencv_protocol import (
    CV_EPS_RVEC_NOISE,
    CV_EPS_TVEC_NOISE,
    cv_hand_eye,
    inv,
    issue_24871,
    opencv_batch,
    pose_error,
    rvec_tvec_diff,
)

import jaxcal as jc
from jaxcal.handeye import _axxb_closed as cf, _motions as mo
from jaxcal.lie import so3

CLOSED = ("tsai", "park", "horaud", "andreff", "daniilidis")
ALL = CLOSED + ("lm",)
# Few programs compile (the closed form is a run-time argument: one program serves all five):
# batches of N_PROBLEMS <= 16 run the single-problem programs (jaxcal/_compile.py), the same as
# single problems of N_POSES; motion sets of shape CASES x N_MOTIONS; the one-sigma check's batch of
# SIGMA_PROBLEMS. (16 noisy problems: lm's mean errors are 0.55-0.6x the closed forms' in rotation,
# 0.69-0.83x in translation, for seeds 2-4.)
N_PROBLEMS, N_POSES = 16, 10
SIGMA_PROBLEMS = 200
CASES, N_MOTIONS = (2, 3), 10


@pytest.fixture(scope="module")
def clean():
    return opencv_batch(seed=1, n_problems=N_PROBLEMS, noise=False)


@pytest.fixture(scope="module")
def noisy():
    return opencv_batch(seed=2, n_problems=N_PROBLEMS, noise=True)


@pytest.fixture(scope="module")
def solved(clean, noisy):
    """Every method on both batches, one batched call each."""
    out = {}
    for name, (G, C, _) in (("clean", clean), ("noisy", noisy)):
        for m in ALL:
            out[name, m] = jc.hand_eye(G, C, method=m)
    return out


@pytest.mark.parametrize("method", ALL)
def test_noise_free_agrees_with_truth_and_opencv(method, clean, solved):
    G, C, X_true = clean
    r = solved["clean", method]
    assert np.all(np.asarray(r.status_code) == 0), r.summary()
    X = np.asarray(r.X)
    assert np.abs(X - X_true).max() < 1e-9
    if method != "lm":
        X_cv = np.array([cv_hand_eye(g, c, method) for g, c in zip(G, C, strict=True)])
        assert np.abs(X - X_cv).max() < 1e-9


@pytest.mark.parametrize("method", CLOSED)
def test_noisy_within_opencv_tolerances(method, noisy, solved):
    _, _, X_true = noisy
    rv, tv = rvec_tvec_diff(solved["noisy", method].X, X_true)
    assert rv.max() < CV_EPS_RVEC_NOISE[method]
    assert tv.max() < CV_EPS_TVEC_NOISE


def test_lm_at_least_as_accurate_as_the_best_closed_form(noisy, solved):
    _, _, X_true = noisy
    errs = {m: pose_error(solved["noisy", m].X, X_true) for m in ALL}
    rot = {m: e[0].mean() for m, e in errs.items()}
    trans = {m: e[1].mean() for m, e in errs.items()}
    assert rot["lm"] <= min(rot[m] for m in CLOSED), rot
    assert trans["lm"] <= min(trans[m] for m in CLOSED), trans
    rv, tv = rvec_tvec_diff(solved["noisy", "lm"].X, X_true)
    assert rv.max() < min(CV_EPS_RVEC_NOISE.values()) and tv.max() < CV_EPS_TVEC_NOISE


def test_lm_one_sigma_matches_the_empirical_spread():
    prob = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(8),
        n_poses=N_POSES,
        rotation_noise=0.001,
        translation_noise=0.002,
        shape=(SIGMA_PROBLEMS,),
    )
    r = jc.hand_eye(prob.T_base_gripper, prob.T_cam_target, method="lm")
    ok = np.asarray(r.status_code) == 0
    assert ok.mean() > 0.95, np.unique(np.asarray(r.status), return_counts=True)
    e = np.asarray(jax.vmap(jc.lie.se3.local)(prob.X, r.X))[ok]
    ratio = np.sqrt((np.asarray(r.std)[ok] ** 2).mean(0)) / e.std(0)
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio


@pytest.mark.parametrize("method", ALL)
def test_opencv_issue_24871_poses(method):
    G, C, X_true = issue_24871()
    r = jc.hand_eye(G, C, method=method)
    assert r.status == "ok"
    assert np.abs(np.asarray(r.X) - X_true).max() < 1e-10
    if method != "lm":
        assert np.abs(cv_hand_eye(G, C, method) - X_true).max() < 1e-10  # fixed OpenCV agrees


@pytest.mark.parametrize("method", ["park", "lm"])
def test_eye_to_hand(method):
    p = jc.sim.hand_eye_problem(jax.random.PRNGKey(7), N_POSES, setup="eye_to_hand")
    G, C = np.asarray(p.T_base_gripper), np.asarray(p.T_cam_target)
    r = jc.hand_eye(G, C, setup="eye_to_hand", method=method)
    assert np.abs(np.asarray(r.X) - np.asarray(p.X)).max() < 1e-9
    X_cv = cv_hand_eye(G, C, "park", setup="eye_to_hand")
    assert np.abs(X_cv - np.asarray(p.X)).max() < 1e-9
    # Eye-in-hand on the same data is a different (wrong) model: far from the truth.
    wrong = jc.hand_eye(G, C, setup="eye_in_hand", method="park")
    assert np.abs(np.asarray(wrong.X) - np.asarray(p.X)).max() > 1e-3


# --------------------------------------------------------------------------------------------
# Pitfalls (docs/handeye.md, 'Pitfalls the implementation guards against'), on motions with the
# closed forms directly
# --------------------------------------------------------------------------------------------


def _exact_motions(X, B):
    """``A = X B X^-1`` so that ``A X = X B`` exactly."""
    return X @ B @ inv(X), B


def se3_np(rotvec, t):
    return pose_np(np.asarray(so3.exp_matrix(jnp.asarray(rotvec, dtype=float))), t)


def pose_np(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _random_motions(rng, m=N_MOTIONS, angle_range=(0.3, 2.5), t_scale=0.5):
    axes = rng.normal(size=(m, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    ang = rng.uniform(*angle_range, m)
    return np.array(
        [se3_np(a * w, rng.uniform(-t_scale, t_scale, 3)) for a, w in zip(axes, ang, strict=False)]
    )


@pytest.fixture(scope="module")
def pitfall_cases():
    """Six exact motion sets (docs/handeye.md, 'Pitfalls the implementation guards against'):
    hand-eye rotations at, near and away from 180 degrees (Tsai's tan(theta/2) diverges there) over
    motions that include exact and near 180-degree turns (w ~ 0: the canonical quaternion sign is
    arbitrary), and orientation-only data (zero translations: Andreff's right-hand side and
    Daniilidis' u1.w1 vanish)."""
    rng = np.random.default_rng(3)
    B = _random_motions(rng)
    for k, ang in ((0, np.pi), (1, np.pi - 1e-7), (2, np.pi - 1e-3)):
        axis = rng.normal(size=3)
        B[k] = se3_np(ang * axis / np.linalg.norm(axis), B[k, :3, 3])
    axis = np.array([0.6, -0.48, 0.64])
    Xs = [se3_np(a * axis, [0.1, -0.2, 0.05]) for a in (np.pi, np.pi - 1e-6, 2.0, 0.3, 1.2)]
    cases = [_exact_motions(X, B) for X in Xs]
    B0 = _random_motions(rng, t_scale=0.0)
    X0 = se3_np([0.3, 0.2, -0.9], [0.0, 0.0, 0.0])
    cases.append(_exact_motions(X0, B0))
    Xs.append(X0)
    A = np.array([c[0] for c in cases]).reshape(*CASES, N_MOTIONS, 4, 4)
    B = np.array([c[1] for c in cases]).reshape(*CASES, N_MOTIONS, 4, 4)
    return A, B, np.array(Xs).reshape(*CASES, 4, 4)


@pytest.mark.parametrize("method", CLOSED)
def test_pitfalls_batched_solve_axxb(method, pitfall_cases):
    A, B, X = pitfall_cases
    r = jc.solve_axxb(A, B, method=method)
    assert r.X.shape == (*CASES, 4, 4) and r.status_code.shape == CASES
    assert np.all(np.asarray(r.status_code) == 0)
    assert np.all(np.isfinite(np.asarray(r.X)))
    err = np.abs(np.asarray(r.X) - X).max(axis=(-2, -1))
    assert err.max() < 1e-9, err
    assert np.all(np.isnan(np.asarray(r.covariance)))  # closed forms report no covariance


_solve_closed = jax.jit(jax.vmap(cf.solve, in_axes=(None, 0, None)))


def test_pitfalls_quaternion_sign_flips_do_not_change_the_answer():
    rng = np.random.default_rng(4)
    X = se3_np([0.4, -1.1, 0.7], [0.1, 0.2, -0.3])
    A, B = _exact_motions(X, _random_motions(rng))
    # Noise, so that the methods' answers differ and each depends on every motion.
    A = A @ np.array(
        [se3_np(rng.normal(0, 1e-3, 3), rng.normal(0, 1e-3, 3)) for _ in range(N_MOTIONS)]
    )
    m = mo.from_matrices(jnp.asarray(A), jnp.asarray(B))
    signs = jnp.asarray(rng.choice([-1.0, 1.0], (4, N_MOTIONS, 2)))
    batch = mo.Motions(
        m.qA * signs[..., :1],
        jnp.broadcast_to(m.tA, (4, N_MOTIONS, 3)),
        m.qB * signs[..., 1:],
        jnp.broadcast_to(m.tB, (4, N_MOTIONS, 3)),
    )
    batch = jax.tree_util.tree_map(lambda a, b: a.at[0].set(b), batch, m)  # first: as computed
    w = jnp.ones(N_MOTIONS)
    for k in range(len(CLOSED)):
        Xs = np.asarray(_solve_closed(jnp.int32(k), batch, w))
        assert np.abs(Xs - Xs[0]).max() < 1e-12, CLOSED[k]
        assert np.abs(Xs[0] - X).max() < 1e-2


def test_pitfalls_units_mm_vs_m(noisy, solved):
    # (e) the separable methods and lm (rotation and translation weighted by their own noise) give
    # the same X after the unit change; Daniilidis' joint SVD mixes units and is left out.
    G, C, _ = noisy
    Gmm, Cmm = G.copy(), C.copy()
    Gmm[..., :3, 3] *= 1000.0
    Cmm[..., :3, 3] *= 1000.0
    for m in ("tsai", "park", "horaud", "andreff", "lm"):
        r_m = np.asarray(solved["noisy", m].X)
        r_mm = np.asarray(jc.hand_eye(Gmm, Cmm, method=m).X)
        # lm: two independent iterative solves, each converged to ~1e-9 of X (a unit-dependent
        # weighting would show at the 1e-3 level); closed forms: round-off.
        tol = 1e-8 if m == "lm" else 1e-9
        assert np.abs(r_mm[..., :3, :3] - r_m[..., :3, :3]).max() < tol, m
        assert np.abs(r_mm[..., :3, 3] / 1000.0 - r_m[..., :3, 3]).max() < tol, m


def test_tiny_pairs_are_skipped_and_counted():
    p = jc.sim.hand_eye_problem(jax.random.PRNGKey(11), N_POSES)
    G, C = np.array(p.T_base_gripper), np.array(p.T_cam_target)
    # Pose 3 repeats pose 2 up to 0.5 degree: pair (2, 3) carries no rotation information.
    G[3] = G[2] @ se3_np(np.radians(0.5) * np.array([0.0, 0.0, 1.0]), [0.01, 0.0, 0.0])
    C[3] = inv(np.asarray(p.X)) @ inv(G[3]) @ np.asarray(p.Y)
    r = jc.hand_eye(G, C, method="park")
    assert int(r.num_used) == 44 and int(r.num_rejected) == 1
    assert np.abs(np.asarray(r.X) - np.asarray(p.X)).max() < 1e-9
    rc = jc.hand_eye(G, C, method="horaud", pairs="consecutive")
    assert int(rc.num_used) == 8 and int(rc.num_rejected) == 1
    assert np.abs(np.asarray(rc.X) - np.asarray(p.X)).max() < 1e-9
