"""AX=YB covariance: the reported 1-sigma matches the Monte-Carlo spread of the joint estimate.

One robot-world cell (fixed geometry), 300 noise realisations of the camera readings, solved in one
vmapped, jitted call (compiled once, at module scope)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import jaxcal as jc
from jaxcal.lie import se3

TRIALS = 300
N = 20


@jax.jit
def _solve_trials(G, C):
    """The robot poses broadcast over the trials, one batched solve (compiled once, at module
    scope); noise scales estimated from the residuals (the default)."""
    return jc.robot_world_hand_eye(jnp.broadcast_to(G, C.shape), C, unit="mm")


def test_one_sigma_matches_empirical_spread():
    cell = jc.sim.robot_world_cell(
        jax.random.PRNGKey(11), N, noise_rotation=0.0, noise_translation=0.0
    )
    keys = jax.random.split(jax.random.PRNGKey(12), TRIALS)
    sigma_r, sigma_t = np.radians(0.1), 0.5
    C = jax.vmap(lambda k: jc.sim.sensor_noise(k, cell.T_cam_world_true, sigma_r, sigma_t))(keys)
    r = _solve_trials(cell.T_base_gripper, C)
    assert np.all(r.ok)
    # Errors as right-perturbation tangents at the truth, the covariance's coordinates.
    err = np.concatenate(
        [np.asarray(se3.local(cell.X, r.X)), np.asarray(se3.local(cell.Y, r.Y))], -1
    )
    empirical = err.std(axis=0)
    predicted = np.sqrt(np.mean(np.asarray(r.std) ** 2, axis=0))
    ratio = predicted / empirical
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio
    # The estimated noise scale matches the simulated one (s^2 about 1 by construction of the
    # weights, so check the RMS residuals against the simulated per-component sigmas instead).
    assert abs(np.median(np.asarray(r.residual_rms_rotation)) / (np.sqrt(3) * sigma_r) - 1) < 0.1
    assert abs(np.median(np.asarray(r.residual_rms_translation)) / (np.sqrt(3) * sigma_t) - 1) < 0.1
    # No bias beyond a fraction of the spread.
    assert np.all(np.abs(err.mean(axis=0)) < 0.25 * empirical)
