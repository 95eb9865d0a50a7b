"""jaxcal/_compile.py: which program a call runs (quick-compiling options for a few problems, XLA's
defaults for batches and for calls traced inside the user's own jit)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcal import _compile


def _recording_jit(calls):
    """A stand-in for jax.jit that records whether each call ran the quick-compiling program."""

    def jit(fun, compiler_options=None, **_):
        def run(*args):
            calls.append(compiler_options == _compile.FAST_COMPILE)
            return fun(*args)

        return run

    return jit


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the quick options are for XLA:CPU")
def test_few_problems_compile_quickly_batches_and_traced_calls_do_not():
    calls = []
    f = _compile.jit_by_size(
        lambda x: 2.0 * x,
        lambda x: _compile.batch_size(x.shape, x.ndim - 1),
        jit=_recording_jit(calls),
    )
    f(np.ones(3))  # one problem
    f(np.ones((_compile.SMALL_BATCH, 3)))  # a small batch
    f(np.ones((_compile.SMALL_BATCH + 1, 3)))  # a large one
    jax.jit(f)(jnp.ones(3))  # traced: inlined into the caller's program
    assert calls == [True, True, False, False]


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the quick options are for XLA:CPU")
def test_small_calls_run_the_small_form():
    # small=: the function compiled for a few problems (e.g. forms that compile quicker).
    f = _compile.jit_by_size(
        lambda x: x + 1.0, lambda x: _compile.batch_size(x.shape, x.ndim - 1), small=lambda x: -x
    )
    np.testing.assert_array_equal(f(np.ones(3)), -np.ones(3))
    big = np.ones((_compile.SMALL_BATCH + 1, 3))
    np.testing.assert_array_equal(f(big), big + 1.0)
    np.testing.assert_array_equal(jax.jit(f)(jnp.ones(3)), 2.0 * np.ones(3))  # traced: default


def test_real_jit_runs_both_ways_and_nested():
    # jax refuses compiler_options on a nested jit: the traced call must take the default program.
    f = _compile.jit_by_size(lambda x: jnp.sin(x) * 2.0, lambda x: x.shape[0])
    x = np.linspace(0.0, 1.0, 4)
    np.testing.assert_allclose(f(x), np.sin(x) * 2.0, rtol=1e-15)
    np.testing.assert_allclose(jax.jit(f)(x), np.sin(x) * 2.0, rtol=1e-15)
    np.testing.assert_allclose(jax.grad(lambda y: f(y).sum())(x), 2.0 * np.cos(x), rtol=1e-14)
