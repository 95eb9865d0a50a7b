"""AX=XB with 20 % gross outliers (issue 3): RANSAC, the robust losses and the default
(``robust="auto"``) recover X within 2x the error of the same solve on the outlier-free data, and
RANSAC's inlier mask (the default's ``outliers``) finds the outliers."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import jaxcal as jc
from jaxcal.lie import se3

N_PROBLEMS, N_POSES, N_BAD = 8, 20, 4  # 4 of 20 stations = 20 %


def _data():
    prob = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(7),
        n_poses=N_POSES,
        rotation_noise=0.002,
        translation_noise=0.005,
        shape=(N_PROBLEMS,),
    )
    # Gross errors on the camera poses of the first N_BAD stations: 10-30 degrees and 5-15 cm.
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(8), 3)
    axis = jax.random.normal(k1, (N_PROBLEMS, N_BAD, 3))
    axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    angle = jax.random.uniform(
        k2, (N_PROBLEMS, N_BAD, 1), minval=np.radians(10), maxval=np.radians(30)
    )
    shift = jax.random.uniform(k3, (N_PROBLEMS, N_BAD, 3), minval=0.05, maxval=0.15)
    bad = se3.exp(jnp.concatenate([angle * axis, shift], -1)) @ prob.T_cam_target[:, :N_BAD]
    C_bad = prob.T_cam_target.at[:, :N_BAD].set(bad)
    return prob, C_bad


def _errors(X, X_true):
    angle, dist = se3.distance(X, X_true)
    return float(np.mean(np.asarray(angle))), float(np.mean(np.asarray(dist)))


def _solves(G, C, C_bad):
    # Batched calls of hand_eye's own compiled cores (one outer jit of all four would be one large
    # program to compile, shared with nothing else).
    return (
        jc.hand_eye(G, C, method="lm", robust=None),
        jc.hand_eye(G, C_bad, method="lm", robust=None),
        jc.hand_eye(G, C_bad, method="lm", ransac=True),
        jc.hand_eye(G, C_bad, method="lm", robust="cauchy"),
        jc.hand_eye(G, C_bad, method="lm"),  # the default, robust="auto"
    )


def test_ransac_and_robust_recover_from_20_percent_outliers():
    prob, C_bad = _data()
    clean, plain, ransac, cauchy, auto = _solves(prob.T_base_gripper, prob.T_cam_target, C_bad)
    e_clean = _errors(clean.X, prob.X)
    e_plain = _errors(plain.X, prob.X)
    # The outliers matter: the plain least-squares answer is far worse than the clean one ...
    assert e_plain[0] > 5 * e_clean[0] and e_plain[1] > 5 * e_clean[1], (e_plain, e_clean)
    # ... and the outlier treatments bring it back within 2x of the outlier-free error.
    for name, r in (("ransac", ransac), ("cauchy", cauchy), ("auto", auto)):
        e = _errors(r.X, prob.X)
        assert e[0] < 2 * e_clean[0] and e[1] < 2 * e_clean[1], (name, e, e_clean)
    inliers = np.asarray(ransac.inliers)
    assert inliers.shape == (N_PROBLEMS, N_POSES)
    assert not inliers[:, :N_BAD].any(), "an injected outlier was kept"
    assert inliers[:, N_BAD:].mean() > 0.9, "too many good stations rejected"
    assert np.all(np.asarray(ransac.num_rejected) >= N_BAD)
    # The default finds the same stations and says so.
    out = np.asarray(auto.outliers)
    assert out[:, :N_BAD].all() and out[:, N_BAD:].mean() < 0.05


def test_robust_loss_with_padded_poses_keeps_every_clean_pose():
    # 20 poses are padded to a size bucket of 24 with masked identity poses: the robust scale must
    # leave the padding out (it once took a NaN median there and rejected every pose).
    p = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(2),
        n_poses=20,
        rotation_noise=np.radians(0.1),
        translation_noise=0.5,
        scale=1000.0,
    )
    G, C = np.asarray(p.T_base_gripper), np.asarray(p.T_cam_target)
    plain = jc.hand_eye(G, C)
    r = jc.hand_eye(G, C, robust="huber")
    assert r.ok and int(r.num_used) == 20 and int(r.num_rejected) == 0
    assert np.all(np.isfinite(np.asarray(r.std)))
    # Clean data: within a fraction of the 1-sigma of the non-robust answer.
    _, dt = se3.distance(r.X, plain.X)
    assert float(dt) < 0.5 * float(np.max(np.asarray(plain.std)[3:]))


def test_a_new_robust_threshold_reuses_the_compiled_program(monkeypatch):
    # The threshold is a run-time value: a second one must not compile again (issue 19), and it
    # must reach the solve (a Cauchy threshold of 50 sigma barely down-weights the bad poses).
    from jaxcal import _program_store
    from jaxcal.handeye import _axxb

    monkeypatch.setattr(_program_store, "directory", lambda: None)  # the jitted path itself
    prob, C_bad = _data()
    G, C, X_true = prob.T_base_gripper[0], C_bad[0], prob.X[0]
    loose = jc.hand_eye(G, C, robust="cauchy", robust_threshold=50.0)
    compiled = _axxb._hand_eye_jit.fast._cache_size()
    tight = jc.hand_eye(G, C, robust="cauchy", robust_threshold=2.0)
    assert _axxb._hand_eye_jit.fast._cache_size() == compiled
    assert _errors(tight.X, X_true)[1] < 0.5 * _errors(loose.X, X_true)[1]
    assert set(np.flatnonzero(np.asarray(tight.outliers))) >= set(range(N_BAD))
