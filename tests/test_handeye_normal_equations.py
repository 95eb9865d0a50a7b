"""The hand-eye pose residual's closed-form normal equations against forward-mode differentiation
of the residual itself, in the right tangents the driver uses (independent truth: jax.jacfwd)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.handeye import _axxb_pose as pf
from jaxcal.lie import se3


# Small and large rotation residuals (Jl^-1); both forms (compact: the single-problem program's).
@pytest.mark.parametrize("compact", [False, True])
@pytest.mark.parametrize("rotation_noise", [1e-3, 0.4])
def test_normal_equations_match_jacfwd(rotation_noise, compact):
    p = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(3),
        n_poses=7,
        rotation_noise=rotation_noise,
        translation_noise=20.0,
        scale=1000.0,
    )
    G, C = jnp.asarray(p.T_base_gripper), jnp.asarray(p.T_cam_target)
    X = jnp.asarray(p.X) @ se3.exp(jnp.array([0.05, -0.02, 0.03, 3.0, -2.0, 1.0]))
    Y = jax.jit(pf.linear_start)(G, C, jnp.ones(7))[1]
    w = jnp.asarray(np.random.default_rng(0).uniform(0.1, 2.0, (7, 6)))

    def weighted(d):
        x = {"X": jc.solve.Pose(X @ se3.exp(d[:6])), "Y": jc.solve.Pose(Y @ se3.exp(d[6:]))}
        return (pf.residual_fn(x, (G, C, None)) * w).ravel()

    # Jitted: op by op these structure-of-arrays forms compile ~1,500 tiny programs (15 s).
    J = jax.jit(jax.jacfwd(weighted))(jnp.zeros(12))
    rw = jax.jit(weighted)(jnp.zeros(12))
    ne = jax.jit(pf.normal_equations, static_argnames="compact")
    r, H, g = ne(X, Y, pf.pack(G, C), w, compact=compact)
    np.testing.assert_allclose(np.asarray(r * w).ravel(), rw, atol=1e-12)
    np.testing.assert_allclose(H, J.T @ J, rtol=0, atol=1e-12 * float(jnp.abs(H).max()))
    np.testing.assert_allclose(g, J.T @ rw, rtol=0, atol=1e-12 * float(jnp.abs(g).max()))


def test_axyb_normal_equations_match_jacfwd():
    from jaxcal.handeye import _axyb

    cell = jc.sim.robot_world_cell(jax.random.PRNGKey(5), 6)
    A, B = jnp.asarray(cell.T_base_gripper), jnp.asarray(cell.T_cam_world)
    X = jnp.asarray(cell.X) @ se3.exp(jnp.array([0.03, 0.01, -0.02, 0.01, 0.02, -0.01]))
    Y = jnp.asarray(cell.Y) @ se3.exp(jnp.array([-0.02, 0.04, 0.01, -0.03, 0.01, 0.02]))
    data = (A, B, pf.pack(se3.inverse(A), B))  # any poses serve for the derivative check
    w = jnp.asarray(np.random.default_rng(1).uniform(0.1, 2.0, (6, 6)))

    def weighted(d):
        x = (jc.solve.Pose(X @ se3.exp(d[:6])), jc.solve.Pose(Y @ se3.exp(d[6:])))
        return (_axyb.axyb_residual(x, data) * w).ravel()

    J = jax.jit(jax.jacfwd(weighted))(jnp.zeros(12))
    rw = jax.jit(weighted)(jnp.zeros(12))
    x = (jc.solve.Pose(X), jc.solve.Pose(Y))
    r, H, g = jax.jit(_axyb.axyb_normal_equations)(x, data, w)
    np.testing.assert_allclose(np.asarray(r * w).ravel(), rw, atol=1e-12)
    np.testing.assert_allclose(H, J.T @ J, rtol=0, atol=1e-12 * float(jnp.abs(H).max()))
    np.testing.assert_allclose(g, J.T @ rw, rtol=0, atol=1e-12 * float(jnp.abs(g).max()))


@pytest.mark.parametrize("compact", [False, True])
def test_whitened_normal_equations_match_jacfwd(compact):
    """Full (correlated) whitening matrices per pose, as the "full" and robot-noise models use."""
    p = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(4), n_poses=7, rotation_noise=0.05, translation_noise=5.0, scale=1000.0
    )
    G, C = jnp.asarray(p.T_base_gripper), jnp.asarray(p.T_cam_target)
    X = jnp.asarray(p.X) @ se3.exp(jnp.array([0.02, 0.03, -0.01, 2.0, 1.0, -3.0]))
    Y = jax.jit(pf.linear_start)(G, C, jnp.ones(7))[1]
    rng = np.random.default_rng(2)
    W = jnp.asarray(rng.normal(size=(7, 6, 6)) + 3.0 * np.eye(6))

    def weighted(d):
        x = {"X": jc.solve.Pose(X @ se3.exp(d[:6])), "Y": jc.solve.Pose(Y @ se3.exp(d[6:]))}
        return jnp.einsum("nij,nj->ni", W, pf.residual_fn(x, (G, C, None))).ravel()

    J = jax.jit(jax.jacfwd(weighted))(jnp.zeros(12))
    rw = jax.jit(weighted)(jnp.zeros(12))
    ne = jax.jit(pf.normal_equations, static_argnames="compact")
    r, H, g = ne(X, Y, pf.pack(G, C), W, compact=compact)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", W, r).ravel(), rw, atol=1e-12)
    np.testing.assert_allclose(H, J.T @ J, rtol=0, atol=1e-12 * float(jnp.abs(H).max()))
    np.testing.assert_allclose(g, J.T @ rw, rtol=0, atol=1e-12 * float(jnp.abs(g).max()))
