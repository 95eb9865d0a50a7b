"""AXB=YCZ statistics: 1-sigma against the Monte-Carlo spread, the 1/sqrt(N) decrease of the joint
estimate's error, and the joint estimate against the classic 2-step."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.lie import se3

TRIALS = 300
SIGMA_R, SIGMA_T = np.radians(0.1), 0.5


@jax.jit
def _solve_trials(A, B, C):
    """One designed cell (fixed geometry), many noise realisations of the sensor readings: the robot
    poses broadcast over the trials, one batched solve (compiled once, at module scope)."""
    A = jnp.broadcast_to(A, B.shape)
    C = jnp.broadcast_to(C, B.shape)
    return jc.solve_axbycz(A, B, C, unit="mm")


def errors(r, c):
    """Per trial: right tangents at the truth of X, Y, Z (18,)."""
    return np.concatenate(
        [np.asarray(se3.local(T_true, T)) for T, T_true in ((r.X, c.X), (r.Y, c.Y), (r.Z, c.Z))], -1
    )


# Slow (38-167 s): Monte-Carlo coverage (passes, ratios 0.93-1.08); tests/test_axbycz_solve.py
# covers AXB=YCZ in the fast suite.
@pytest.mark.slow
def test_one_sigma_matches_empirical_spread():
    c = jc.sim.multi_robot_cell(
        jax.random.PRNGKey(20),
        20,
        n_fixed_a=8,
        n_fixed_c=8,
        noise_rotation=0.0,
        noise_translation=0.0,
    )
    keys = jax.random.split(jax.random.PRNGKey(21), TRIALS)
    B = jax.vmap(lambda k: jc.sim.sensor_noise(k, c.B_true, SIGMA_R, SIGMA_T))(keys)
    r = _solve_trials(c.A, B, c.C)
    assert np.all(r.ok)
    err = errors(r, c)
    ratio = np.sqrt(np.mean(np.asarray(r.std) ** 2, axis=0)) / err.std(axis=0)
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio
    assert np.all(np.abs(err.mean(axis=0)) < 0.25 * err.std(axis=0))


def rms_errors(r, c):
    """RMS over trials of the rotation angle and translation distance of X, Y, Z (6,)."""
    out = []
    for T, T_true in ((r.X, c.X), (r.Y, c.Y), (r.Z, c.Z)):
        a, d = se3.distance(T, T_true)
        out += [np.sqrt(np.mean(np.asarray(a) ** 2)), np.sqrt(np.mean(np.asarray(d) ** 2))]
    return np.array(out)


@pytest.mark.slow
def test_error_decreases_as_one_over_sqrt_n():
    """General data (both robots moving, Kronecker start): 16, 64, 256 measurements, 32 cells each.
    The log-log slope of every RMS error (rotation and translation of X, Y, Z) is -1/2."""
    sizes = (16, 64, 256)
    rms = []
    for k, n in enumerate(sizes):
        c = jc.sim.multi_robot_cell(jax.random.PRNGKey(30 + k), n, batch=(32,))
        r = jc.solve_axbycz(c.A, c.B, c.C, unit="mm")
        assert np.all(r.ok)
        rms.append(rms_errors(r, c))
    slopes = np.polyfit(np.log(sizes), np.log(np.array(rms)), 1)[0]
    assert np.all(np.abs(slopes + 0.5) < 0.1), slopes


@pytest.mark.slow
def test_joint_estimate_beats_two_step():
    """Same data (a held-still group per robot plus general moves), 64 cells: the joint LM over all
    measurements is more accurate on average than solving the two sub-problems separately."""
    c = jc.sim.multi_robot_cell(jax.random.PRNGKey(40), 20, n_fixed_a=8, n_fixed_c=8, batch=(64,))
    joint = jc.solve_axbycz(c.A, c.B, c.C, unit="mm")
    two = jc.solve_axbycz(c.A, c.B, c.C, method="two_step", unit="mm")
    assert np.all(joint.ok) and np.all(two.ok)
    assert np.all(rms_errors(joint, c) < rms_errors(two, c))
