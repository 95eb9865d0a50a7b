"""Small dense linear algebra in plain jnp (no LAPACK custom calls), shared by every solver.

Why not ``jnp.linalg``: under ``vmap`` on CPU each batched LAPACK call (``syevd``, ``gesdd``,
``potrf``...) fans its batch out over XLA's intra-op thread pool and blocks until it is done. When
the thunk executor runs two such calls at once on a pool with as many threads (two cores), both
workers wait for each other forever: the batched solve hangs in ``block_until_ready`` (seen here
with jaxlib 0.10.2, stack in ``jax::ParallelBatchMap``). These routines are elementwise arithmetic
on the batch, which never blocks, and for matrices of size 3 to 12 they are also faster.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from ._branch import cond_any

SWEEPS = {2: 2, 3: 5, 4: 5, 6: 6, 8: 7, 9: 7}


def _rotation(app, aqq, apq):
    """Jacobi rotation ``(c, s)`` that zeroes ``a_pq`` (Numerical Recipes' stable formula)."""
    tiny = jnp.finfo(apq.dtype).tiny
    theta = (aqq - app) / (2.0 * jnp.where(apq == 0.0, 1.0, apq))
    t = jnp.sign(theta) / (jnp.abs(theta) + jnp.sqrt(theta * theta + 1.0))
    t = jnp.where(theta == 0.0, 1.0, t)
    t = jnp.where(jnp.abs(apq) <= tiny, 0.0, t)
    c = 1.0 / jnp.sqrt(t * t + 1.0)
    return c, t * c


def eigh(S, sweeps: int | None = None, looped: bool = False, adaptive: bool = False):
    """Eigen-decomposition of a symmetric ``(n, n)`` matrix by cyclic Jacobi rotations.

    Returns ``(evals, evecs)`` like ``jnp.linalg.eigh``: ascending eigenvalues, eigenvectors in the
    columns. Jacobi converges quadratically; the fixed sweep count reaches double precision for
    ``n <= 12`` and handles repeated eigenvalues (any basis of the eigenspace is returned). For 3x3
    the rotations are unrolled on separate scalars (fast) unless ``looped``; larger matrices run
    :func:`_eigh_parallel`. ``adaptive`` (``n >= 4``) stops once the off-diagonal part is at
    round-off instead of after a fixed number of sweeps: faster, but not reverse-differentiable.
    """
    n = S.shape[-1]
    sweeps = SWEEPS.get(n, 10) if sweeps is None else sweeps
    A = 0.5 * (S + S.T)
    if n <= 3 and not looped:
        A, V = _eigh_unrolled(A, sweeps)
    elif n <= 3:
        A, V = _eigh_looped(A, sweeps)
    else:
        A, V = _eigh_parallel(A, sweeps, adaptive)
    evals = jnp.diagonal(A)
    order = jnp.argsort(evals)
    return evals[order], V[:, order]


def _eigh_unrolled(A, sweeps):
    n = A.shape[-1]
    pairs = [(p, q) for p in range(n - 1) for q in range(p + 1, n)]
    upper = [(i, j) for i in range(n) for j in range(i, n)]
    key = lambda i, j: (i, j) if i <= j else (j, i)  # noqa: E731

    def rotate(a, v, p, q):
        apq = a[(p, q)]
        c, s = _rotation(a[(p, p)], a[(q, q)], apq)
        t = s / c
        tau = s / (1.0 + c)
        a = dict(a)
        a[(p, p)] = a[(p, p)] - t * apq
        a[(q, q)] = a[(q, q)] + t * apq
        a[(p, q)] = jnp.zeros_like(apq)
        for r in range(n):
            if r in (p, q):
                continue
            arp, arq = a[key(r, p)], a[key(r, q)]
            a[key(r, p)] = arp - s * (arq + tau * arp)
            a[key(r, q)] = arq + s * (arp - tau * arq)
        v = list(v)
        for r in range(n):
            vrp, vrq = v[r * n + p], v[r * n + q]
            v[r * n + p] = vrp - s * (vrq + tau * vrp)
            v[r * n + q] = vrq + s * (vrp - tau * vrq)
        return a, tuple(v)

    def sweep(_, carry):
        a, v = carry
        a = dict(zip(upper, a, strict=True))
        for p, q in pairs:
            a, v = rotate(a, v, p, q)
        return tuple(a[k] for k in upper), v

    eye = jnp.eye(n, dtype=A.dtype)
    a0 = tuple(A[i, j] for i, j in upper)
    v0 = tuple(eye[i, j] for i in range(n) for j in range(n))
    a, v = jax.lax.fori_loop(0, sweeps, sweep, (a0, v0))
    a = dict(zip(upper, a, strict=True))
    full = jnp.stack([jnp.stack([a[key(i, j)] for j in range(n)]) for i in range(n)])
    return full, jnp.stack(v).reshape(n, n)


def _eigh_parallel(A, sweeps, adaptive=False):
    """Cyclic Jacobi in the parallel odd-even order: each loop step rotates ``n/2`` disjoint
    neighbouring pairs at once ``(0,1), (2,3), ...`` then ``(1,2), (3,4), ...`` and swaps each
    pair after rotating it, so every pair of indices meets once in ``n`` steps (the odd-even
    transposition network; Brent & Luk 1985 for parallel Jacobi orderings). Neighbouring pairs are
    strided slices: no gathers or scatters, which dominate a one-rotation-at-a-time loop under
    ``vmap``. Odd ``n`` gets a decoupled zero row/column (its off-diagonal entries stay exactly
    zero, so it is never rotated), removed afterwards."""
    n = A.shape[-1]
    odd = n % 2 == 1
    if odd:
        A = jnp.pad(A, ((0, 1), (0, 1)))
    m = A.shape[-1]

    def rotate_rows(M, c, s):
        # Rows (2k, 2k+1) of M become (s r0 + c r1, c r0 - s r1): rotated, then swapped.
        r0, r1 = M[0::2], M[1::2]
        c, s = c[:, None], s[:, None]
        return jnp.stack([s * r0 + c * r1, c * r0 - s * r1], axis=1).reshape(M.shape)

    def rotate_cols(M, c, s):
        r0, r1 = M[:, 0::2], M[:, 1::2]
        return jnp.stack([s * r0 + c * r1, c * r0 - s * r1], axis=2).reshape(M.shape)

    def half(A, Vt, lo, hi):
        B = A[lo:hi, lo:hi]
        d = jnp.diagonal(B)
        c, s = _rotation(d[0::2], d[1::2], jnp.diagonal(B[0::2, 1::2]))
        if lo == 0 and hi == m:
            return rotate_cols(rotate_rows(A, c, s), c, s), rotate_rows(Vt, c, s)
        A = jnp.concatenate([A[:lo], rotate_rows(A[lo:hi], c, s), A[hi:]], axis=0)
        A = jnp.concatenate([A[:, :lo], rotate_cols(A[:, lo:hi], c, s), A[:, hi:]], axis=1)
        return A, jnp.concatenate([Vt[:lo], rotate_rows(Vt[lo:hi], c, s), Vt[hi:]], axis=0)

    def step(_, carry):
        A, Vt = half(*carry, 0, m)
        return half(A, Vt, 1, m - 1) if m > 2 else (A, Vt)

    init = (A, jnp.eye(m, dtype=A.dtype))
    if not adaptive:
        A, Vt = jax.lax.fori_loop(0, sweeps * (m // 2), step, init)
    else:
        # Stop after the sweep that leaves the off-diagonal part at round-off of the matrix (under
        # vmap: once every matrix of the batch has). A while_loop: not reverse-differentiable.
        def off_diagonal_left(carry):
            k, (A, _) = carry
            sq = A * A
            off = jnp.sum(jnp.where(jnp.eye(m, dtype=bool), 0.0, sq))
            return (k < sweeps) & (off > 1e-30 * jnp.sum(sq))

        def sweep(carry):
            k, state = carry
            return k + 1, jax.lax.fori_loop(0, m // 2, step, state)

        A, Vt = jax.lax.while_loop(off_diagonal_left, sweep, (0, init))[1]
    V = Vt.T
    if odd:
        # The padded index moved with the swaps: drop the row of the padding and its column.
        k = jnp.argmax(jnp.abs(V[n]))
        keep = jnp.arange(m - 1) + (jnp.arange(m - 1) >= k)
        A, V = A[keep][:, keep], V[:n][:, keep]
    return A, V


def _eigh_looped(A, sweeps):
    n = A.shape[-1]
    pq = jnp.array([(p, q) for p in range(n - 1) for q in range(p + 1, n)], dtype=jnp.int32)
    n_pairs = pq.shape[0]

    def step(k, carry):
        A, V = carry
        p, q = pq[k % n_pairs, 0], pq[k % n_pairs, 1]
        c, s = _rotation(A[p, p], A[q, q], A[p, q])
        rp, rq = A[p], A[q]
        A = A.at[p].set(c * rp - s * rq).at[q].set(s * rp + c * rq)
        cp, cq = A[:, p], A[:, q]
        A = A.at[:, p].set(c * cp - s * cq).at[:, q].set(s * cp + c * cq)
        vp, vq = V[:, p], V[:, q]
        V = V.at[:, p].set(c * vp - s * vq).at[:, q].set(s * vp + c * vq)
        return A, V

    return jax.lax.fori_loop(0, sweeps * n_pairs, step, (A, jnp.eye(n, dtype=A.dtype)))


def top_eigenvector(S, squarings: int = 16, first: int | None = 9):
    """Unit eigenvector of the largest eigenvalue of a symmetric positive semi-definite ``S`` by
    repeated squaring: ``S^(2^k)`` (rescaled) tends to ``v v^T`` as ``(l2 / l1)^(2^k)``, so 16
    squarings resolve eigenvalue ratios up to 0.9994 to double precision (a nearly repeated top
    eigenvalue leaves ``v`` anywhere in its eigenspace). The sign is arbitrary.

    ``first``: squarings taken before a convergence test (one squaring more changes the rescaled
    power by <= 1e-8: its error, the square of the change, is then at round-off); the rest, up to
    ``squarings``, run only where that fails, and under ``vmap`` only for batches where some
    problem needs them (:func:`jaxcal._branch.cond_any`). The default suits ratios up to ~0.96
    (Andreff's ``K K^T`` of 20 noisy poses: 0.78-0.93), which then take 10; ``None``: always
    ``squarings``."""

    def square(_, P):
        P = P @ P
        return P / jnp.maximum(jnp.max(jnp.abs(P)), 1e-300)

    # A loop, not unrolled: one squaring in the compiled program (this runs in every solver's
    # covariance and in the hand-eye start).
    P = S / jnp.maximum(jnp.max(jnp.abs(S)), 1e-300)
    if first is None or first + 1 >= squarings:
        P = jax.lax.fori_loop(0, squarings, square, P)
    else:
        P_first = jax.lax.fori_loop(0, first, square, P)
        P = square(0, P_first)
        settled = jnp.max(jnp.abs(P - P_first)) <= 1e-8
        P = cond_any(
            ~settled,
            lambda P: jax.lax.fori_loop(0, squarings - first - 1, square, P),
            lambda P: P,
            P,
        )
    # P ~ v v^T: its largest entry sits on the diagonal, in the column of v's largest component.
    k = jnp.argmax(jnp.max(jnp.abs(P), axis=0))
    v = S @ P[:, k]
    return v / jnp.maximum(jnp.sqrt(jnp.sum(v * v)), 1e-300)


def mm(a, b):
    """``a @ b`` over leading batch axes as an unrolled elementwise sum over the inner index: tiny
    batched matrix products (3x3 to 6x6) are slow on CPU under ``vmap`` as dots."""
    return sum(a[..., :, k, None] * b[..., None, k, :] for k in range(a.shape[-1]))


def det3(M):
    """Determinant of ``(..., 3, 3)`` matrices (cofactor expansion)."""
    return (
        M[..., 0, 0] * (M[..., 1, 1] * M[..., 2, 2] - M[..., 1, 2] * M[..., 2, 1])
        - M[..., 0, 1] * (M[..., 1, 0] * M[..., 2, 2] - M[..., 1, 2] * M[..., 2, 0])
        + M[..., 0, 2] * (M[..., 1, 0] * M[..., 2, 1] - M[..., 1, 1] * M[..., 2, 0])
    )


def horn_matrix(M):
    """Horn's symmetric 4x4 ``N`` of a 3x3 ``M``: ``q^T N q = tr(R(q)^T M)`` for unit ``q = (w, x,
    y, z)`` (Horn 1987, eq. 43)."""
    m = M
    return jnp.array(
        [
            [m[0, 0] + m[1, 1] + m[2, 2], m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]],
            [m[2, 1] - m[1, 2], m[0, 0] - m[1, 1] - m[2, 2], m[0, 1] + m[1, 0], m[0, 2] + m[2, 0]],
            [m[0, 2] - m[2, 0], m[0, 1] + m[1, 0], m[1, 1] - m[0, 0] - m[2, 2], m[1, 2] + m[2, 1]],
            [m[1, 0] - m[0, 1], m[0, 2] + m[2, 0], m[1, 2] + m[2, 1], m[2, 2] - m[0, 0] - m[1, 1]],
        ]
    )


def nearest_rotation(M):
    """The rotation closest to a 3x3 ``M`` in the Frobenius norm (maximiser of ``tr(R^T M)``), never
    a reflection: the unit quaternion of the largest eigenvalue of Horn's ``N``
    (:func:`horn_matrix`), equivalent to ``U diag(1, 1, det(U V^T)) V^T`` of the SVD. A rank-1
    ``M``, which fixes no rotation, leaves the answer anywhere in the family that fits it."""
    # N + s I with s = sqrt(3) |M|_F >= sigma_1 + sigma_2 + sigma_3 >= |every eigenvalue of N| is
    # positive semi-definite with the same top eigenvector: found by squaring, a loop of one 4x4
    # product in the compiled program (Jacobi's sweeps compiled ~400 operations per call site).
    # For M near a rotation the eigenvalues are ~(6, 2, 2, 2): ratio 1/3.
    N = horn_matrix(M)
    s = jnp.sqrt(3.0 * jnp.sum(M * M))
    # 5 squarings, then the test: (1/3)^32 ~ 1e-15 near a rotation.
    return quat_to_matrix(top_eigenvector(N + s * jnp.eye(4, dtype=N.dtype), first=5))


def quat_to_matrix(q):
    """Rotation matrix of a unit quaternion ``(w, x, y, z)``, entry by entry."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(r, -1) for r in rows], -2)


def pinv_solve(N, b, rel_tol: float = 1e-12):
    """``N^+ b`` for a symmetric positive semi-definite ``N`` (finite when ``N`` is singular),
    differentiable in ``N`` and ``b`` (:func:`pinv`)."""
    return pinv(N, rel_tol) @ b


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def pinv(N, rel_tol: float = 1e-12):
    """Pseudo-inverse of a symmetric positive semi-definite ``N`` over its eigenvalues above
    ``rel_tol`` times the largest. Its derivative is the constant-rank rule for symmetric ``N``
    (Golub & Pereyra 1973, eq. 4.12), written with this function itself so that every order is
    finite: reverse mode through the Jacobi sweeps met 0 * inf once an off-diagonal entry had
    underflowed, and gave NaN gradients through every closed form that solves with ``N^+``."""
    evals, evecs = eigh(N)
    good = evals > rel_tol * jnp.maximum(evals[-1], 1e-300)
    inv = jnp.where(good, 1.0 / jnp.where(good, evals, 1.0), 0.0)
    return (evecs * inv[None, :]) @ evecs.T


@pinv.defjvp
def _pinv_jvp(rel_tol, primals, tangents):
    (N,), (dN,) = primals, tangents
    Np = pinv(N, rel_tol)
    dN = 0.5 * (dN + dN.T)
    null = jnp.eye(N.shape[-1], dtype=N.dtype) - Np @ N  # projector off N's range
    side = Np @ Np @ dN @ null
    return Np, -Np @ dN @ Np + side + side.T


def sym_solve(H, b, rel_tol: float = 1e-12):
    """``H^-1 b`` for a symmetric (possibly indefinite) ``H``; directions with ``|eigenvalue|``
    below ``rel_tol`` times the largest are left out."""
    evals, evecs = eigh(H)
    big = jnp.maximum(jnp.max(jnp.abs(evals)), 1e-300)
    good = jnp.abs(evals) > rel_tol * big
    inv = jnp.where(good, 1.0 / jnp.where(good, evals, 1.0), 0.0)
    return evecs @ (inv * (evecs.T @ b))


def cholesky(A):
    """Lower Cholesky factor of symmetric positive definite ``(..., n, n)`` matrices (column by
    column; leading dimensions batch without LAPACK)."""
    n = A.shape[-1]
    L = jnp.zeros_like(A)
    for j in range(n):
        d = jnp.sqrt(A[..., j, j] - jnp.sum(L[..., j, :j] ** 2, -1))
        col = (A[..., j + 1 :, j] - jnp.sum(L[..., j + 1 :, :j] * L[..., j, None, :j], -1)) / d[
            ..., None
        ]
        L = L.at[..., j, j].set(d).at[..., j + 1 :, j].set(col)
    return L


def inverse_lower(L):
    """``L^-1`` of lower triangular ``(..., n, n)`` matrices by forward substitution (no LAPACK)."""
    n = L.shape[-1]
    eye = jnp.eye(n, dtype=L.dtype)
    X = jnp.zeros_like(L)
    for i in range(n):
        acc = jnp.einsum("...k,...kj->...j", L[..., i, :i], X[..., :i, :])
        X = X.at[..., i, :].set((eye[i] - acc) / L[..., i, i, None])
    return X


def whitening_matrix(S):
    """``L^-1`` with ``S = L L^T`` (``(..., n, n)`` symmetric positive definite): ``|L^-1 r|^2 =
    r^T S^-1 r``."""
    return inverse_lower(cholesky(S))


def spd_inverse(S):
    """``S^-1`` of symmetric positive definite ``(..., n, n)`` matrices, through the Cholesky
    factor (``S^-1 = L^-T L^-1``)."""
    Li = whitening_matrix(S)
    return jnp.sum(Li[..., :, :, None] * Li[..., :, None, :], -3)  # broadcast, not tiny dots


def logdet_spd(S):
    """``log det S`` of symmetric positive definite ``(..., n, n)`` matrices (``2 sum log
    diag(L)``; NaN where ``S`` is not positive definite)."""
    return 2.0 * jnp.sum(jnp.log(jnp.diagonal(cholesky(S), axis1=-2, axis2=-1)), -1)


def cho_solve(L, b):
    """Solve ``L L^T x = b`` for a vector or the columns of a matrix ``b``."""
    n = L.shape[-1]
    y = jnp.zeros_like(b)
    for i in range(n):
        y = y.at[i].set((b[i] - jnp.tensordot(L[i, :i], y[:i], 1)) / L[i, i])
    x = jnp.zeros_like(b)
    for i in reversed(range(n)):
        x = x.at[i].set((y[i] - jnp.tensordot(L[i + 1 :, i], x[i + 1 :], 1)) / L[i, i])
    return x


def spd_solve(A, b):
    """``A^-1 b`` for a symmetric positive definite ``A``."""
    return cho_solve(cholesky(A), b)


def lstsq(M, b, rel_tol: float = 1e-12):
    """Minimum-norm least-squares ``x`` of ``M x = b`` (``(m, n)``, ``m >= n`` small) by the normal
    equations with unit-norm columns (Jacobi preconditioning keeps mixed units, rad beside mm,
    from squaring the condition number's scale part)."""
    scale = jnp.sqrt(jnp.sum(M * M, axis=0))
    scale = jnp.where(scale > 0, scale, 1.0)
    Ms = M / scale
    return pinv_solve(Ms.T @ Ms, Ms.T @ b, rel_tol) / (scale if b.ndim == 1 else scale[:, None])


def svd_top(K):
    """Top singular triple ``(u, s, v)`` of a small ``(m, n)`` ``K``: ``v`` the top eigenvector of
    ``K^T K`` by :func:`top_eigenvector` (the Kronecker matrices of Shah's and Wu's closed forms are
    close to rank one, so their top singular value stands well apart; a full Jacobi eigen-solve of
    the 9x9 cost 2.5x as much batched). Signs are arbitrary, ``u`` and ``v`` consistent."""
    v = top_eigenvector(K.T @ K)
    u = K @ v
    s = jnp.sqrt(jnp.sum(u * u))
    return u / jnp.maximum(s, 1e-300), s, v


def _smallest_right_singular_vector(M):
    return jnp.linalg.svd(M, full_matrices=False)[2][-1]


# LAPACK one matrix at a time under vmap (a loop, so no batched kernel can block); custom_vmap has
# no differentiation rule of its own: null_vector's custom_jvp below gives it one.
_sequential_null_vector = jax.custom_batching.sequential_vmap(_smallest_right_singular_vector)


@jax.custom_jvp
def null_vector(M):
    """Unit right singular vector of the smallest singular value of ``(m, n)`` ``M``, for matrices
    too large for Jacobi (``n`` ~ 90). Differentiable where that singular value is simple (the
    sign LAPACK picks is locally constant): a start built on it carries its derivative into every
    answer that depends on the start (e.g. through noise weights estimated there)."""
    return _sequential_null_vector(M)


@null_vector.defjvp
def _null_vector_jvp(primals, tangents):
    # Eigenvector perturbation of S = M^T M (S v = lam v, |v| = 1): (S - lam I) dv = -(I - v v^T)
    # dS v with v^T dv = 0; adding c v v^T makes the matrix positive definite on the whole space
    # without changing dv (Magnus 1985, Thm. 1).
    (M,), (dM,) = primals, tangents
    v = _sequential_null_vector(M)
    S = M.T @ M
    Sv = M.T @ (M @ v)
    lam = v @ Sv
    c = jnp.maximum(jnp.trace(S) / S.shape[0], 1e-300)
    eye = jnp.eye(S.shape[0], dtype=S.dtype)
    K = S - lam * eye + c * jnp.outer(v, v)
    dS_v = dM.T @ (M @ v) + M.T @ (dM @ v)
    rhs = dS_v - v * (v @ dS_v)
    return v, -cho_solve_looped(cholesky_looped(K), rhs)


def householder_qr(A):
    """Householder QR of a tall ``(m, n)`` ``A`` (``m >= n``): ``(V, beta, R)`` with ``R`` the ``(n,
    n)`` upper triangle and column ``k`` of ``V`` (zero above row ``k``) the reflector
    ``H_k = I - beta_k v_k v_k^T`` (Golub & Van Loan, Algorithm 5.2.1; as accurate as LAPACK's
    ``geqrf``). A ``fori_loop`` over the columns with row masks keeps the compiled program small."""
    m, n = A.shape
    rows = jnp.arange(m)

    def step(k, carry):
        R, V, beta = carry
        below = rows >= k
        x = jnp.where(below, R[:, k], 0.0)
        norm_x = jnp.sqrt(jnp.sum(x * x))
        xk = R[k, k]
        alpha = -jnp.where(xk >= 0, 1.0, -1.0) * norm_x  # sign choice avoids cancellation
        v = x - alpha * (rows == k)
        vv = jnp.sum(v * v)
        b = jnp.where(vv > 0, 2.0 / jnp.where(vv > 0, vv, 1.0), 0.0)
        R = R - b * jnp.outer(v, v @ R)
        return R, V.at[:, k].set(v), beta.at[k].set(b)

    zeros = jnp.zeros((m, n), A.dtype)
    R, V, beta = jax.lax.fori_loop(0, n, step, (A, zeros, jnp.zeros(n, A.dtype)))
    return V, beta, jnp.triu(R[:n])


def apply_qt(V, beta, b):
    """``Q^T b`` for ``b`` of length ``m`` (reflectors from :func:`householder_qr`)."""

    def step(k, b):
        v = V[:, k]
        return b - beta[k] * v * jnp.dot(v, b)

    return jax.lax.fori_loop(0, V.shape[1], step, b)


def apply_q(V, beta, y):
    """``Q y`` for ``y`` of length ``m``."""
    n = V.shape[1]

    def step(i, y):
        k = n - 1 - i
        v = V[:, k]
        return y - beta[k] * v * jnp.dot(v, y)

    return jax.lax.fori_loop(0, n, step, y)


def _safe_diag(R, rel_tol):
    d = jnp.diagonal(R)
    keep = jnp.abs(d) > rel_tol * jnp.maximum(jnp.max(jnp.abs(d)), 1e-300)
    return keep, jnp.where(keep, d, 1.0)


def solve_upper(R, b, rel_tol: float = 1e-13):
    """``R^-1 b`` by back substitution; components on a pivot below ``rel_tol`` times the largest
    are set to zero (a rank-deficient ``R`` gives a finite basic solution, never NaN)."""
    n = R.shape[0]
    keep, d = _safe_diag(R, rel_tol)

    def step(j, x):
        i = n - 1 - j
        xi = (b[i] - jnp.dot(R[i], x)) / d[i]  # x is still zero at and before i
        return x.at[i].set(jnp.where(keep[i], xi, 0.0))

    return jax.lax.fori_loop(0, n, step, jnp.zeros_like(b))


def solve_upper_transpose(R, b, rel_tol: float = 1e-13):
    """``R^-T b`` by forward substitution (same pivot guard as :func:`solve_upper`)."""
    n = R.shape[0]
    keep, d = _safe_diag(R, rel_tol)

    def step(i, y):
        yi = (b[i] - jnp.dot(R[:, i], y)) / d[i]  # y is still zero at and after i
        return y.at[i].set(jnp.where(keep[i], yi, 0.0))

    return jax.lax.fori_loop(0, n, step, jnp.zeros_like(b))


# -- derivative rules for the closed-form fits (geometry) ------------------------------------------
# Differentiating through the Jacobi sweeps meets 0 * inf once the off-diagonal entries have
# underflowed, so every closed form whose answer is differentiated (the geometry fits, the hand-eye
# closed forms, the starts that feed a solve's estimated noise weights: PnP, kinematic planes)
# uses these instead, and pinv solves with its own rule.


@jax.custom_jvp
def eigh_ad(S):
    """:func:`eigh` with the analytic first-order perturbation rule as its derivative
    (``dw = diag(V^T dS V)``, ``dV = V (F o V^T dS V)``, ``F_ij = 1 / (w_j - w_i)``; pairs closer
    than rounding get ``F = 0``, so a repeated eigenvalue gives finite, not infinite,
    derivatives)."""
    return eigh(S)


@eigh_ad.defjvp
def _eigh_ad_jvp(primals, tangents):
    (S,), (dS,) = primals, tangents
    w, V = eigh(S)
    dS = 0.5 * (dS + dS.T)
    P = V.T @ dS @ V
    gap = w[None, :] - w[:, None]
    tiny = 1e-13 * jnp.maximum(jnp.max(jnp.abs(w)), 1e-300)
    F = jnp.where(jnp.abs(gap) > tiny, 1.0 / jnp.where(jnp.abs(gap) > tiny, gap, 1.0), 0.0)
    return (w, V), (jnp.diagonal(P), V @ (F * P))


def lstsq_ad(M, b, ridge: float = 1e-13):
    """Least-squares ``x`` of ``M x = b`` (``(m, n)``, ``m >= n`` small, ``b`` a vector) by Cholesky
    on the column-scaled normal equations with a rounding-level ridge: plain arithmetic, so its
    derivative is the exact least-squares derivative for full column rank, and a rank-deficient
    ``M`` gives a finite (ridge-regularised) answer instead of NaN. For the well-posed closed forms
    of the geometry fits (Kasa sphere and circle, the laser's linear step); :func:`lstsq` is the
    minimum-norm variant."""
    scale = jnp.sqrt(jnp.sum(M * M, axis=0))
    scale = jnp.where(scale > 0, scale, 1.0)
    Ms = M / scale
    N = Ms.T @ Ms + ridge * jnp.eye(M.shape[1], dtype=M.dtype)
    return spd_solve(N, Ms.T @ b) / scale


def cholesky_looped(A):
    """Lower Cholesky factor of a symmetric positive definite ``(n, n)`` matrix, one column per
    ``fori_loop`` step (right-looking, masked rank-1 updates): a compiled program of constant size,
    unlike :func:`cholesky`'s unrolled columns, for the solvers' inner loops."""
    n = A.shape[-1]
    idx = jnp.arange(n)

    def step(j, carry):
        S, L = carry
        d = jnp.sqrt(S[j, j])
        col = jnp.where(idx > j, S[:, j] / d, 0.0)
        col = col.at[j].set(d)
        below = jnp.where(idx > j, col, 0.0)
        S = S - below[:, None] * below[None, :]
        return S, L.at[:, j].set(col)

    return jax.lax.fori_loop(0, n, step, (A, jnp.zeros_like(A)))[1]


def cho_solve_looped(L, b):
    """Solve ``L L^T x = b`` (vector ``b``) by forward and back substitution in ``fori_loop``s."""
    n = L.shape[-1]

    def forward(i, y):
        return y.at[i].set((b[i] - jnp.dot(L[i], y)) / L[i, i])  # y is zero at and after i

    y = jax.lax.fori_loop(0, n, forward, jnp.zeros_like(b))

    def backward(k, x):
        i = n - 1 - k
        return x.at[i].set((y[i] - jnp.dot(L[:, i], x)) / L[i, i])  # x is zero at and before i

    return jax.lax.fori_loop(0, n, backward, jnp.zeros_like(b))


def normal_cholesky_solve(N, g, ridge: float = 1e-13, refine: int = 2):
    """``x`` of the normal equations ``N x = g`` (``N = M^T M``, ``g = M^T b``), scaled to unit
    diagonal and solved with :func:`cholesky_looped` (a compiled program of constant size and
    ``O(n^3)`` work, where :func:`lstsq`'s Jacobi eigen-solver loops over every pair of columns). A
    rounding-level ridge keeps a rank-deficient ``N`` finite; ``refine`` steps of iterative
    refinement with the same factor take its bias back out (a factor ``ridge / lambda`` each, with
    ``lambda`` the scaled eigenvalue: ill-conditioned but regular systems such as Li's AX = YB with
    3 poses, ``lambda ~ 1e-7``, were off by ``1e-13 / lambda`` relative without them)."""
    scale = jnp.sqrt(jnp.diagonal(N))
    scale = jnp.where(scale > 0, scale, 1.0)
    Ns = N / (scale[:, None] * scale[None, :])
    L = cholesky_looped(Ns + ridge * jnp.eye(N.shape[0], dtype=N.dtype))
    gs = g / scale
    x = cho_solve_looped(L, gs)
    for _ in range(refine):
        x = x + cho_solve_looped(L, gs - Ns @ x)
    return x / scale
