"""Weak motions (issue 14, part 3): rotation axes spread below ``min_axis_angle`` are answered by
``hand_eye(method="lm")`` with status ``WEAK`` and a covariance that shows the weak direction;
``strict=True`` and the closed forms refuse them; exactly parallel axes give an infinite 1-sigma
there; the ML estimate along the weak direction is no worse than the best closed form's."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.lie import se3
from jaxcal.solve import status

N_POSES, N_CELLS = 20, 24
SIGMA_R, SIGMA_T = np.radians(0.1), 0.0005  # rad, m
CLOSED = ("tsai", "park", "horaud", "andreff", "daniilidis")


def _weak_cells(seed: int, n_cells: int, spread_deg: float):
    """Eye-in-hand cells whose motions from the first station all rotate about (nearly) the
    gripper's z axis: ``G_i = G_0 Exp([theta_i a_i, t_i])``, ``a_i`` = z tilted by ``N(0,
    spread_deg)`` per component, ``|theta_i|`` 17-46 deg, 0.1 m translations; the camera poses
    ``C = X^-1 G^-1 Y`` with the sensor noise of ``jc.sim.add_pose_noise``."""
    rng = np.random.default_rng(seed)
    scale_x = np.array([1, 1, 1, 0.05, 0.05, 0.05])
    X = np.asarray(se3.exp(jnp.asarray(rng.normal(size=(n_cells, 6)) * scale_x)))
    Y = np.asarray(se3.exp(jnp.asarray(rng.normal(size=(n_cells, 6)) * [1, 1, 1, 0.3, 0.3, 0.3])))
    G0 = np.asarray(
        se3.exp(jnp.asarray(rng.normal(size=(n_cells, 1, 6)) * [1, 1, 1, 0.3, 0.3, 0.3]))
    )
    tilt = np.radians(spread_deg) * rng.normal(size=(n_cells, N_POSES, 2))
    axis = np.concatenate([tilt, np.ones((n_cells, N_POSES, 1))], -1)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = rng.uniform(0.3, 0.8, size=(n_cells, N_POSES, 1)) * rng.choice(
        [-1, 1], (n_cells, N_POSES, 1)
    )
    angle[:, 0] = 0.0
    step = np.concatenate([angle * axis, 0.1 * rng.normal(size=axis.shape)], -1)
    step[:, 0] = 0.0
    G = G0 @ np.asarray(se3.exp(jnp.asarray(step)))
    C_true = np.linalg.inv(X)[:, None] @ np.linalg.inv(G) @ Y[:, None]
    key = jax.random.PRNGKey(seed)
    C = np.asarray(jc.sim.add_pose_noise(key, jnp.asarray(C_true), SIGMA_R, SIGMA_T))
    return G, C, X


def _weak_axis_in_x(X):
    """The motions' common axis (base/gripper z) in X's own axes, ``(..., 3)``."""
    return np.swapaxes(X[..., :3, :3], -1, -2)[..., :, 2]


def _errors(X_est, X_true):
    """Rotation error (rad) and the translation error along / across the weak axis (X's axes)."""
    angle, _ = se3.distance(jnp.asarray(X_est), jnp.asarray(X_true))
    d = np.einsum("...ji,...j->...i", X_true[..., :3, :3], X_est[..., :3, 3] - X_true[..., :3, 3])
    a = _weak_axis_in_x(X_true)
    along = np.abs(np.sum(d * a, -1))
    across = np.linalg.norm(d - np.sum(d * a, -1, keepdims=True) * a, axis=-1)
    return np.asarray(angle), along, across


def test_weak_motions_answered_with_their_weak_direction():
    G, C, X = _weak_cells(0, 1, 0.7)
    r = jc.hand_eye(G[0], C[0], unit="m")
    assert int(r.status_code) == status.WEAK and not r.ok
    msg = str(r.status)
    assert msg.startswith("weakly determined: translation of X along") and " m;" in msg, msg
    # The reported weak direction is the motions' axis, and its 1-sigma dwarfs the others.
    cov_t = np.asarray(r.covariance)[3:6, 3:6]
    evals, evecs = np.linalg.eigh(cov_t)
    a = _weak_axis_in_x(X[0])
    assert abs(evecs[:, -1] @ a) > np.cos(np.radians(5)), (evecs[:, -1], a)
    assert np.sqrt(evals[-1]) > 10 * np.sqrt(evals[-2])
    assert f"{np.sqrt(evals[-1]):.3g} m" in msg
    # What is determined is recovered within its 1-sigma scale.
    angle, along, across = _errors(np.asarray(r.X), X[0])
    assert float(angle) < 4 * np.max(np.asarray(r.std)[:3])
    assert float(along) < 4 * np.sqrt(evals[-1]) and float(across) < 4 * np.sqrt(evals[-2])
    assert "weakly determined" in r.summary()


def test_strict_and_closed_forms_refuse_weak_motions():
    G, C, _ = _weak_cells(1, 1, 0.7)
    with pytest.raises(ValueError, match="parallel.*strict=False answers"):
        jc.hand_eye(G[0], C[0], strict=True)
    # The closed forms screen all pairs (whose axes spread more than the motions from the first
    # station): exactly parallel axes.
    G, C, _ = _weak_cells(2, 1, 0.0)
    with pytest.raises(ValueError, match="parallel.*method='lm'"):
        jc.hand_eye(G[0], C[0], method="park")


def test_exactly_parallel_axes_give_an_infinite_sigma_along_the_axis():
    G, C, _ = _weak_cells(2, 1, 0.0)
    r = jc.hand_eye(G[0], C[0], unit="m")
    assert int(r.status_code) == status.WEAK
    assert "not determined at all (1-sigma inf)" in str(r.status)
    std = np.asarray(r.std)
    assert np.all(np.isfinite(std[:3])), std  # the rotation is determined (through translations)
    assert not np.all(np.isfinite(std[3:]))


# Slow (~26 s: a batched lm and a batched closed-form program): the fast
# test_weak_motions_answered_with_their_weak_direction checks the weak answer against the truth.
@pytest.mark.slow
def test_weak_direction_no_worse_than_the_best_closed_form():
    # One batched call per method over the same cells (batches answer with a status, no raise).
    G, C, X = _weak_cells(3, N_CELLS, 0.7)
    lm = jc.hand_eye(G, C)
    assert np.all(np.asarray(lm.status_code) == status.WEAK)
    e_lm = [np.median(e) for e in _errors(np.asarray(lm.X), X)]
    best = None
    for m in CLOSED:
        r = jc.hand_eye(G, C, method=m)
        e = [np.median(v) for v in _errors(np.asarray(r.X), X)]
        best = e if best is None else [min(a, b) for a, b in zip(best, e, strict=True)]
    # rotation, along the weak axis, across it: each no worse than the best closed form's
    assert e_lm[0] <= best[0] and e_lm[1] <= best[1] and e_lm[2] <= best[2], (e_lm, best)
