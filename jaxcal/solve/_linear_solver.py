"""A lineax solver for the small dense systems of calibration problems, in plain jnp.

optimistix's default ``lx.QR`` (and ``lx.Cholesky``, ``lx.SVD``) call LAPACK, whose batched CPU
kernels in jaxlib 0.10 deadlock when two of them run at once on a two-thread pool (see
:mod:`jaxcal._linalg`). Calibration problems have at most a few dozen unknowns, so a Householder QR
written in elementwise arithmetic is as accurate as LAPACK's, as fast at these sizes, and never
blocks.
"""

from __future__ import annotations

from typing import Any

import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import lineax as lx
from jax.flatten_util import ravel_pytree

from .. import _linalg as la


class DenseQR(lx.AbstractLinearSolver):
    """Least-squares (``m >= n``) or minimum-norm (``m < n``) solution of ``A x = b`` for a small
    dense operator, by Householder QR of the materialised matrix (of ``A^T`` when ``A`` is wide).

    Like ``lx.QR`` it is exact for full-rank operators; on a rank-deficient one (a pivot below
    ``1e-13`` of the largest) it returns a finite basic solution instead of NaN.
    """

    def init(self, operator, options: dict[str, Any]):
        del options
        A = operator.as_matrix()
        m, n = A.shape
        wide = n > m
        V, beta, R = la.householder_qr(A.T if wide else A)
        structures = eqxi.Static((operator.in_structure(), operator.out_structure()))
        return V, beta, R, eqxi.Static(wide), structures

    def compute(self, state, vector, options: dict[str, Any]):
        del options
        V, beta, R, wide, structures = state
        in_structure, _ = structures.value
        b = ravel_pytree(vector)[0]
        if wide.value:
            # A^T = Q R: the minimum-norm solution of A x = b is Q R^-T b.
            y = la.solve_upper_transpose(R, b)
            x = la.apply_q(V, beta, jnp.zeros(V.shape[0], y.dtype).at[: y.shape[0]].set(y))
        else:
            x = la.solve_upper(R, la.apply_qt(V, beta, b)[: R.shape[0]])
        # Non-finite data (NaN/inf in one problem, status NONFINITE) give a non-finite system here;
        # lineax's linear_solve (throw=True inside optimistix's implicit JVP) would raise for the
        # whole batch under vmap, so jax.grad of a batch with one bad problem failed. Zero here:
        # that problem's gradient stays non-finite through its data, the others are untouched.
        x = jnp.where(jnp.isfinite(x), x, 0.0)
        unravel = ravel_pytree(
            jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), in_structure)
        )[1]
        return unravel(x), lx.RESULTS.successful, {}

    def transpose(self, state, options: dict[str, Any]):
        V, beta, R, wide, structures = state
        in_structure, out_structure = structures.value
        return (
            V,
            beta,
            R,
            eqxi.Static(not wide.value),
            eqxi.Static((out_structure, in_structure)),
        ), options

    def conj(self, state, options: dict[str, Any]):
        return state, options

    def assume_full_rank(self) -> bool:
        return True
