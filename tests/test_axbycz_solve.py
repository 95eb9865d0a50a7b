"""AXB=YCZ: exact recovery from every initialisation, refusal of unidentifiable data, validation,
batching and implicit gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.lie import se3


def cell(key=0, n=20, n_fixed_a=8, n_fixed_c=8, noise=0.0, **kw):
    return jc.sim.multi_robot_cell(
        jax.random.PRNGKey(key),
        n,
        n_fixed_a=n_fixed_a,
        n_fixed_c=n_fixed_c,
        noise_rotation=np.radians(0.1) * noise,
        noise_translation=0.5 * noise,
        **kw,
    )


def assert_recovers(r, c, tol=1e-9):
    assert r.status == "ok", r.status
    for T, T_true in ((r.X, c.X), (r.Y, c.Y), (r.Z, c.Z)):
        np.testing.assert_allclose(np.asarray(T)[:3, :3], np.asarray(T_true)[:3, :3], atol=tol)
        np.testing.assert_allclose(np.asarray(T)[:3, 3], np.asarray(T_true)[:3, 3], atol=tol * 1000)


@pytest.mark.parametrize("method", ["lm", "two_step", "kronecker"])
def test_noise_free_recovery_designed_experiment(method):
    """Both robots moving, plus a group with robot 1 still and one with robot 2 still."""
    c = cell()
    assert (
        c.A.shape == (36, 4, 4)
        and int(jnp.sum(c.group == 1)) == 8
        and int(jnp.sum(c.group == 2)) == 8
    )
    np.testing.assert_allclose(np.asarray(c.A @ c.X @ c.B), np.asarray(c.Y @ c.C @ c.Z), atol=1e-9)
    r = jc.solve_axbycz(c.A, c.B, c.C, method=method, unit="mm")
    assert_recovers(r, c)
    assert r.method == method and r.covariance.shape == (18, 18) and r.std.shape == (18,)
    assert int(r.num_used) == 36 and int(r.rank) == 18
    if method == "lm":
        text = r.summary()
        assert all(f"{u} =" in text for u in "XYZ")


def test_noise_free_recovery_general_data_kronecker_start():
    """No robot ever held still: the sign-free Kronecker form starts the refinement (36
    measurements, the designed experiment's count: the same compiled program)."""
    c = cell(1, n=36, n_fixed_a=0, n_fixed_c=0)
    assert_recovers(jc.solve_axbycz(c.A, c.B, c.C, unit="mm"), c)


def test_noise_free_recovery_groups_only():
    """Only the two held-still groups (the 2-step experiment), 18 measurements each (36: the
    designed experiment's count, the same compiled program)."""
    c = cell(2, n=0, n_fixed_a=18, n_fixed_c=18)
    assert_recovers(jc.solve_axbycz(c.A, c.B, c.C, unit="mm"), c)


def test_degenerate_data_are_refused():
    c = cell(3)
    n = c.A.shape[0]
    const = lambda T: jnp.broadcast_to(T[0], T.shape)  # noqa: E731
    # C and B never change (so A cannot either): one configuration repeated.
    with pytest.raises(ValueError, match="C and B never change"):
        jc.solve_axbycz(const(c.A), const(c.B), const(c.C), unit="mm")
    # Robot 2 never moves: A varies, the sensor sees the marker move.
    A = c.A
    B = se3.inverse(c.X) @ se3.inverse(A) @ c.Y @ const(c.C) @ c.Z
    with pytest.raises(ValueError, match="C never changes.*only X and Y C Z"):
        jc.solve_axbycz(A, B, const(c.C), unit="mm")
    # Robot 1 never moves.
    B = se3.inverse(c.X) @ se3.inverse(const(c.A)) @ c.Y @ c.C @ c.Z
    with pytest.raises(ValueError, match="A never changes.*only Z and Y\\^-1 A X"):
        jc.solve_axbycz(const(c.A), B, c.C, unit="mm")
    # In a batch (as under jit/vmap) the status says so and the good problem is unaffected.
    r = jc.solve_axbycz(
        jnp.stack([const(c.A), c.A]),
        jnp.stack([const(c.B), c.B]),
        jnp.stack([const(c.C), c.C]),
        unit="mm",
    )
    assert r.status[0].startswith("degenerate") and r.status[1] == "ok"
    assert r.X.shape == (2, 4, 4) and n == 36


def test_rank_deficiency_is_named():
    """Robot 1 rotating about one axis only: X's translation along it trades off against Y."""
    c = cell(4, n=36, n_fixed_a=0, n_fixed_c=0)
    key = jax.random.PRNGKey(40)
    ang = jax.random.uniform(key, (36,), minval=-2.0, maxval=2.0)
    R = jax.vmap(lambda a: se3.exp(jnp.array([0.0, 0.0, a, 0.0, 0.0, 0.0])))(ang)[:, :3, :3]
    A = se3.from_rt(R, c.A[:, :3, 3])
    B = se3.inverse(c.X) @ se3.inverse(A) @ c.Y @ c.C @ c.Z
    with pytest.raises(ValueError, match="rank deficient.*X translation"):
        jc.solve_axbycz(A, B, c.C, unit="mm")


@pytest.mark.slow
def test_no_closed_form_start():
    c = cell(5, n=8, n_fixed_a=0, n_fixed_c=0)
    with pytest.raises(ValueError, match="no closed-form start.*init="):
        jc.solve_axbycz(c.A, c.B, c.C, unit="mm")
    with pytest.raises(ValueError, match="at least 10"):
        jc.solve_axbycz(c.A, c.B, c.C, method="kronecker")
    with pytest.raises(ValueError, match="at least 10"):
        jc.solve_axbycz(c.A, c.B, c.C, init="kronecker")


@pytest.mark.parametrize("traced", [False, True])
def test_explicit_start_triple(traced):
    """init=(X0, Y0, Z0), what the 'no closed-form start' error tells the user to pass (8 general
    measurements, too few for the Kronecker form): it raised TypeError (unhashable array, the
    triple was a static argument of the compiled solve), eagerly and under jit."""
    c = cell(5, n=8, n_fixed_a=0, n_fixed_c=0)
    nudge = se3.exp(jnp.array([0.02, -0.01, 0.015, 2.0, -1.0, 1.5]))
    start = tuple(np.asarray(T @ nudge) for T in (c.X, c.Y, c.Z))
    if traced:
        r = jax.jit(lambda A, B, C, s: jc.solve_axbycz(A, B, C, init=s))(c.A, c.B, c.C, start)
    else:
        r = jc.solve_axbycz(np.asarray(c.A), np.asarray(c.B), np.asarray(c.C), init=start)
    assert_recovers(r, c)


def test_input_validation():
    c = cell(6)
    with pytest.raises(ValueError, match="same shape"):
        jc.solve_axbycz(c.A, c.B[:-1], c.C)
    with pytest.raises(ValueError, match="NaN"):
        jc.solve_axbycz(c.A, c.B.at[0, 0, 3].set(jnp.inf), c.C)
    with pytest.raises(ValueError, match="method"):
        jc.solve_axbycz(c.A, c.B, c.C, method="wu")
    with pytest.raises(ValueError, match="init"):
        jc.solve_axbycz(c.A, c.B, c.C, init="prob1")
    with pytest.raises(ValueError, match="init"):
        jc.solve_axbycz(c.A, c.B, c.C, init=(c.X, c.Y))
    with pytest.raises(ValueError, match="noise"):
        jc.solve_axbycz(c.A, c.B, c.C, noise=(1e-3, -1.0))


@pytest.mark.slow
def test_gradient_through_the_solution():
    """``jax.grad`` of an entry of ``Y`` with respect to the sensor readings agrees with central
    finite differences (noise given; estimated noise is checked in tests/test_gradients.py)."""
    c = cell(7, noise=1.0)
    noise = (c.noise_rotation, c.noise_translation)

    def f(B):
        return jc.solve_axbycz(c.A, B, c.C, noise=noise, unit="mm").Y[0, 3]

    g = jax.grad(f)(c.B)
    d = jnp.zeros_like(c.B).at[:, :3, 3].set(jax.random.normal(jax.random.PRNGKey(70), (36, 3)))
    h = 1e-3
    fd = (f(c.B + h * d) - f(c.B - h * d)) / (2 * h)
    np.testing.assert_allclose(float(jnp.sum(g * d)), float(fd), rtol=1e-5, atol=1e-8)


def test_bad_options_are_refused_before_solving():
    c = cell(3)
    for steps in (0, -1):
        with pytest.raises(ValueError, match="solve_axbycz: max_steps must be an integer >= 1"):
            jc.solve_axbycz(c.A, c.B, c.C, max_steps=steps)
    for tol in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="solve_axbycz: still_tol must be non-negative"):
            jc.solve_axbycz(c.A, c.B, c.C, still_tol=tol)
