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
def test_a_small_batch_runs_the_single_problem_program_per_problem():
    # one_problem=: a batch of at most SMALL_BATCH problems runs the one-problem program once per
    # problem (no program per batch shape), and the results are stacked in the batch's shape.
    shapes = []

    def jit(fun, compiler_options=None, **_):
        def run(x, scale):
            shapes.append((compiler_options == _compile.FAST_COMPILE, np.shape(x)))
            return {"y": fun(x, scale), "n": jnp.sum(x)}

        return run

    def one_problem(args, kwargs):
        x, scale = args
        lead = np.shape(x)[:-1]
        if not lead:
            return None
        flat = np.reshape(x, (-1, np.shape(x)[-1]))
        return lead, [((row, scale), kwargs) for row in flat]

    f = _compile.jit_by_size(
        lambda x, scale: scale * x,
        lambda x, scale: _compile.batch_size(x.shape, x.ndim - 1),
        jit=jit,
        one_problem=one_problem,
    )
    x = np.arange(2 * 3 * 4, dtype=float).reshape(2, 3, 4)
    out = f(x, 2.0)
    assert shapes == [(True, (4,))] * 6
    np.testing.assert_array_equal(out["y"], 2.0 * x)
    np.testing.assert_array_equal(out["n"], x.sum(-1))
    shapes.clear()
    f(np.ones((_compile.SMALL_BATCH + 1, 4)), 2.0)  # a large batch: one call, batched
    assert shapes == [(False, (_compile.SMALL_BATCH + 1, 4))]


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


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the split is for XLA:CPU")
def test_a_large_batch_is_split_over_threads_and_joined_in_order(monkeypatch):
    monkeypatch.setenv("JAXCAL_THREADS", "3")
    shapes = []

    def fun(x, scale, offset):
        shapes.append(x.shape)  # traced once per compiled chunk shape
        return {"y": x * scale + offset, "s": jnp.sum(x, -1)}, x[..., 0] > 0.5

    f = _compile.jit_by_size(fun, lambda x, *_: x.shape[0], batch_args=(0,))
    x = np.random.default_rng(0).uniform(size=(101, 4))  # 3 chunks of 34, the last one padded
    (out, flag) = f(x, 2.0, np.arange(4.0))
    np.testing.assert_array_equal(out["y"], x * 2.0 + np.arange(4.0))
    np.testing.assert_array_equal(out["s"], x.sum(-1))
    np.testing.assert_array_equal(flag, x[:, 0] > 0.5)
    assert out["y"].shape == (101, 4) and isinstance(out["y"], jax.Array)
    assert shapes == [(34, 4)]  # one compile for the three chunks
    f(x + 1.0, 2.0, np.arange(4.0))
    assert shapes == [(34, 4)]  # the same shape again: nothing new
    # Fewer than MIN_CHUNK problems per thread: not split.
    f(x[: 2 * _compile.MIN_CHUNK - 1], 1.0, np.zeros(4))
    assert shapes[-1] == (2 * _compile.MIN_CHUNK - 1, 4)


# Slow (~20 s of compiles); the fast suite splits real hand-eye batches too (test_noise_models'
# 64 cells on two cores) and checks them against the simulated truth.
@pytest.mark.slow
@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the split is for XLA:CPU")
def test_hand_eye_batch_split_over_threads_matches_one_problem_at_a_time(monkeypatch):
    import jaxcal as jc

    monkeypatch.setenv("JAXCAL_THREADS", "2")
    monkeypatch.setattr(_compile, "MIN_CHUNK", 8)
    p = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(5),
        10,
        rotation_noise=0.002,
        translation_noise=0.5,
        scale=1000.0,
        shape=(_compile.SMALL_BATCH + 3,),
    )
    G, C = np.asarray(p.T_base_gripper), np.asarray(p.T_cam_target)
    batch = jc.hand_eye(G, C)  # 19 problems: two chunks of 10, the last padded
    assert batch.X.shape == (19, 4, 4) and batch.covariance.shape == (19, 6, 6)
    for k in (0, 9, 10, 18):  # both sides of the chunk boundary and the last problem
        one = jc.hand_eye(G[k], C[k])
        np.testing.assert_allclose(batch.X[k], one.X, rtol=0, atol=1e-9)
        np.testing.assert_allclose(batch.std[k], one.std, rtol=1e-6)
        assert int(batch.status_code[k]) == int(one.status_code)
        np.testing.assert_array_equal(batch.inliers[k], one.inliers)


def test_the_callers_vmap_inside_their_jit_traces_the_function_in_place():
    # study.monte_carlo's case: jit(vmap(solve one problem)); the function must see the batch.
    calls = []
    seen = []

    def fun(x):
        seen.append(type(x).__name__)
        return 2.0 * x

    f = _compile.jit_by_size(fun, lambda x: 1, jit=_recording_jit(calls))
    out = jax.jit(jax.vmap(f))(jnp.arange(3.0))
    np.testing.assert_array_equal(out, [0.0, 2.0, 4.0])
    assert calls == [] and seen == ["BatchTracer"]
    jax.vmap(f)(jnp.arange(3.0))  # an eager vmap keeps the compiled program
    assert len(calls) == 1


def test_a_small_simulated_batch_is_its_problems_one_by_one():
    # sim.hand_eye_problem(shape=...) with at most SMALL_BATCH problems runs the one-problem
    # program per key of jax.random.split(key, n): problem k is the single problem of key k.
    import jaxcal as jc

    key = jax.random.PRNGKey(3)
    batch = jc.sim.hand_eye_problem(key, 6, rotation_noise=0.002, shape=(2, 3))
    keys = jax.random.split(key, 6)
    for k, (i, j) in ((0, (0, 0)), (5, (1, 2))):
        one = jc.sim.hand_eye_problem(keys[k], 6, rotation_noise=0.002)
        for a, b in zip(
            jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(batch), strict=True
        ):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[i, j])


def test_compact_forms_trace_hand_eye_small_program_in_a_vmap_inside_jit(monkeypatch):
    # study.monte_carlo's quick tier: inside compact_forms(), a solver traced in place under the
    # caller's vmap-in-jit takes its compact forms (hand_eye's compact normal equations); outside,
    # the full ones. Only traced here (the two forms' agreement: test_handeye_normal_equations).
    import jaxcal as jc
    from jaxcal.handeye import _axxb_pose as pf

    seen = []
    compact, full = pf.normal_fn_compact, pf.normal_fn
    monkeypatch.setattr(pf, "normal_fn_compact", lambda *a: seen.append("compact") or compact(*a))
    monkeypatch.setattr(pf, "normal_fn", lambda *a: seen.append("full") or full(*a))
    prob = jc.sim.hand_eye_problem(jax.random.PRNGKey(2), n_poses=8, shape=(3,))
    G, C = prob.T_base_gripper, prob.T_cam_target
    jax.jit(jax.vmap(lambda G, C: jc.hand_eye(G, C).X)).trace(G, C)
    assert set(seen) == {"full"}
    seen.clear()
    with _compile.compact_forms():
        jax.jit(jax.vmap(lambda G, C: jc.hand_eye(G, C).X)).trace(G, C)
    assert set(seen) == {"compact"}
    assert not _compile._COMPACT_FORMS.get()  # reset on leaving
