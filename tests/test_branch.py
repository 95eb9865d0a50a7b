"""jaxcal._branch.cond_any: lax.cond's values and derivatives, a real branch under vmap."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxcal._branch import cond_any


def _true(x, y):
    return {"a": jnp.sqrt(x) * y, "b": x**2}  # sqrt: an infinite slope at 0 where not taken


def _false(x, y):
    return {"a": x * y, "b": x + 1.0}


def _ref(x, y):
    return jax.lax.cond(x > 1.0, _true, _false, x, y)


def _ours(x, y):
    return cond_any(x > 1.0, _true, _false, x, y)


X = jnp.array([0.0, 1.5, 0.2, 4.0])
Y = jnp.array(2.0)


def test_values_match_lax_cond_single_batched_nested_and_jitted():
    for f in (jax.vmap(_ours, (0, None)), jax.jit(jax.vmap(_ours, (0, None)))):
        np.testing.assert_array_equal(f(X, Y)["a"], jax.vmap(_ref, (0, None))(X, Y)["a"])
    np.testing.assert_array_equal(_ours(X[1], Y)["b"], _ref(X[1], Y)["b"])
    XX = jnp.stack([X, X + 0.5])
    nested = jax.vmap(jax.vmap(_ours, (0, None)), (0, None))(XX, Y)
    np.testing.assert_array_equal(
        nested["b"], jax.vmap(jax.vmap(_ref, (0, None)), (0, None))(XX, Y)["b"]
    )


def test_derivatives_match_lax_cond_and_nothing_leaks_from_the_branch_not_taken():
    def total(f):
        return lambda x, y: jnp.sum(jax.vmap(f, (0, None))(x, y)["a"])

    for argnums in (0, 1):
        ours = jax.grad(total(_ours), argnums)(X, Y)
        ref = jax.grad(total(_ref), argnums)(X, Y)
        np.testing.assert_allclose(ours, ref, rtol=1e-15)
        assert np.all(np.isfinite(ours))  # sqrt'(0) is inf: not taken at x = 0
    np.testing.assert_allclose(
        jax.vmap(jax.grad(lambda x: _ours(x, Y)["a"]))(X),
        jax.vmap(jax.grad(lambda x: _ref(x, Y)["a"]))(X),
    )
    np.testing.assert_allclose(jax.jacfwd(lambda x: _ours(x, Y)["b"])(X[3]), 8.0)
    np.testing.assert_allclose(jax.grad(lambda x: _ours(x, Y)["a"])(X[1]), 1.0 / np.sqrt(1.5))


def test_the_branch_runs_on_a_batch_only_when_some_problem_takes_it():
    ran = []

    def true_fn(x):
        jax.debug.callback(lambda: ran.append(1))
        return x * 2.0

    f = jax.jit(jax.vmap(lambda x: cond_any(x > 1.0, true_fn, lambda x: x, x)))
    np.testing.assert_array_equal(f(jnp.array([0.1, 0.2])), [0.1, 0.2])
    jax.effects_barrier()
    assert ran == []
    np.testing.assert_array_equal(f(jnp.array([0.1, 2.0])), [0.1, 4.0])
    jax.effects_barrier()
    assert ran


def test_derivatives_under_jit():
    g = jax.jit(jax.grad(lambda x, y: jnp.sum(jax.vmap(_ours, (0, None))(x, y)["a"])))
    ref = jax.grad(lambda x, y: jnp.sum(jax.vmap(_ref, (0, None))(x, y)["a"]))(X, Y)
    np.testing.assert_allclose(g(X, Y), ref, rtol=1e-15)
    np.testing.assert_allclose(
        jax.jit(jax.grad(lambda x: _ours(x, Y)["a"]))(X[1]), 1 / np.sqrt(1.5)
    )


def test_a_held_operand_may_feed_code_without_a_derivative():
    # A while loop (no reverse mode) on an operand held by stop_gradient, the other one moving.
    def halve_until_small(m, x):
        small = jax.lax.while_loop(lambda v: v > 1.0, lambda v: v / 2.0, m)
        return small * x

    def f(x):
        m = jax.lax.stop_gradient(x * 10.0)
        return jnp.sum(
            jax.vmap(lambda m, x: cond_any(x > 1.0, halve_until_small, lambda m, x: x, m, x))(m, x)
        )

    x = jnp.array([0.5, 1.5, 3.0])
    expected = [1.0, 15.0 / 16.0, 30.0 / 32.0]  # d/dx of x, small(15) * x, small(30) * x
    np.testing.assert_allclose(jax.grad(f)(x), expected)


def test_branches_may_close_over_traced_values():
    @jax.jit
    def f(x, scale):
        offset = jnp.eye(2)[0] * scale  # made inside the jit: traced

        def one(x):
            return cond_any(x[0] > 1.0, lambda x: x + offset, lambda x: x - offset, x)

        return jax.vmap(one)(x)

    out = f(jnp.array([[0.0, 0.0], [2.0, 2.0]]), 3.0)
    np.testing.assert_array_equal(out, [[-3.0, 0.0], [5.0, 2.0]])
    g = jax.grad(lambda s: jnp.sum(f(jnp.array([[0.0, 0.0], [2.0, 2.0]]), s)))(3.0)
    assert float(g) == 0.0  # -1 + 1
