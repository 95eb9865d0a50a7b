"""A conditional that stays a branch under ``vmap``.

``jax.lax.cond`` with a batched predicate becomes a ``select``: both branches run for every
problem of the batch. Where one branch is an expensive fallback that few problems need (the
hand-eye start on weak motions), the whole batch then pays for it. :func:`cond_any` runs the
fallback over the batch only when some problem in it takes it, and then selects per problem, as
``lax.cond`` would.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

try:  # jax has no public name for it (0.10): without it every call takes the custom rules
    from jax._src.interpreters.batching import BatchTracer as _BatchTracer
except ImportError:  # pragma: no cover
    _BatchTracer = None


def _under_vmap(x) -> bool:
    """Whether ``x`` is being traced by ``vmap`` right now."""
    return _BatchTracer is None or isinstance(x, _BatchTracer)


def cond_any(pred, true_fn: Callable, false_fn: Callable, *operands):
    """``jax.lax.cond(pred, true_fn, false_fn, *operands)``; where it is traced under ``vmap``
    (also nested; hand_eye's own vmap of its core), ``true_fn`` runs on the batch only if any
    ``pred`` in it is true. Differentiable (forward and reverse mode: the derivative is
    ``lax.cond``'s, both branches selected).

    Outside ``vmap``, or where the batching comes only after tracing (a ``jit``-ed function
    vmapped later, a ``vmap`` of a gradient), it is ``lax.cond`` itself: the custom rules below run
    only where the operands are batched as traced, and a single problem keeps the plain branch's
    speed (measured, one 20-pose hand_eye: 0.47 ms forward, 1.49 ms gradient with lax.cond;
    0.77 / 2.85 ms through the custom rules)."""
    if not any(_under_vmap(x) for x in jax.tree_util.tree_leaves((pred, operands))):
        return jax.lax.cond(pred, true_fn, false_fn, *operands)
    # Values the branches close over (say an array made under the caller's jit) become operands:
    # custom_vmap and custom_jvp functions must not close over traced values.
    true_c, true_consts = jax.closure_convert(true_fn, *operands)
    false_c, false_consts = jax.closure_convert(false_fn, *operands)
    n_ops, n_true = len(operands), len(true_consts)
    operands = (*operands, *true_consts, *false_consts)

    def true_fn(*ops):
        return true_c(*ops[:n_ops], *ops[n_ops : n_ops + n_true])

    def false_fn(*ops):
        return false_c(*ops[:n_ops], *ops[n_ops + n_true :])

    # The predicate travels as a float (0 or 1): a boolean input of a custom_jvp function has no
    # transpose in reverse mode.
    def plain(p, ops):
        return jax.lax.cond(p > 0.5, true_fn, false_fn, *ops)

    @jax.custom_batching.custom_vmap
    def branch(p, ops):
        return plain(p, ops)

    @branch.def_vmap
    def _batched(axis_size, in_batched, p, ops):
        p_b, ops_b = in_batched
        p = p if p_b else jnp.broadcast_to(p, (axis_size,))
        ops = jax.tree_util.tree_map(
            lambda x, b: x if b else jnp.broadcast_to(x, (axis_size, *jnp.shape(x))), ops, ops_b
        )
        false_out = jax.vmap(lambda o: false_fn(*o))(ops)

        def mixed():
            true_out = jax.vmap(lambda o: true_fn(*o))(ops)
            on = p > 0.5
            pick = lambda t, f: jnp.where(on.reshape(on.shape + (1,) * (t.ndim - 1)), t, f)  # noqa: E731
            return jax.tree_util.tree_map(pick, true_out, false_out)

        out = jax.lax.cond(jnp.any(p > 0.5), mixed, lambda: false_out)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    # custom_vmap has no autodiff of its own. The derivative is the one lax.cond has under vmap,
    # written out: both branches, each fed held (stop_gradient) copies of the inputs where it is
    # not taken, the outputs selected, so a branch's inf/NaN derivative where it is not taken
    # cannot leak (jax issue 1052). (lax.cond itself cannot be used here: batched after its JVP,
    # it would hold the tangents, which reverse mode cannot transpose.)
    @jax.custom_jvp
    def differentiable(p, ops):
        return branch(p, ops)

    def _jvp(primals, tangents):
        (p, ops), (_, dots) = primals, tangents  # the predicate's tangent is not used
        on = p > 0.5
        leaves, tree = jax.tree_util.tree_flatten(ops)
        dleaves = jax.tree_util.tree_leaves(
            dots, is_leaf=lambda x: isinstance(x, jax.custom_derivatives.SymbolicZero)
        )
        # Only the operands with a tangent are differentiated: one held by stop_gradient (say a
        # matrix only decided on) may feed code that has no derivative (an adaptive while loop).
        live = [
            not isinstance(d, jax.custom_derivatives.SymbolicZero)
            and jnp.issubdtype(jnp.result_type(x), jnp.inexact)
            for x, d in zip(leaves, dleaves, strict=True)
        ]

        def taken(fn, flag):
            def run(*moving):
                it = iter(moving)
                full = [next(it) if m else x for x, m in zip(leaves, live, strict=True)]
                held = [jnp.where(flag, x, jax.lax.stop_gradient(x)) for x in full]
                return fn(*jax.tree_util.tree_unflatten(tree, held))

            moving = [x for x, m in zip(leaves, live, strict=True) if m]
            dmoving = [d for d, m in zip(dleaves, live, strict=True) if m]
            return jax.jvp(run, moving, dmoving)

        (t, t_dot), (f, f_dot) = taken(true_fn, on), taken(false_fn, ~on)
        pick = lambda a, b: jax.tree_util.tree_map(lambda x, y: jnp.where(on, x, y), a, b)  # noqa: E731
        return pick(t, f), pick(t_dot, f_dot)

    differentiable.defjvp(_jvp, symbolic_zeros=True)
    return differentiable(jnp.asarray(pred).astype(jnp.result_type(float)), operands)
