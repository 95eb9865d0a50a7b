"""Input validation at the Python boundary, shared by every solver.

Checks run only on concrete values: inside ``jax.jit``/``vmap``/``grad`` the inputs are tracers, the
checks are skipped, and solvers report problems through their ``status`` codes instead.
"""

from __future__ import annotations

import jax
import numpy as np


def is_traced(*values) -> bool:
    """True when any leaf of ``values`` is a JAX tracer (we are inside a transformation)."""
    leaves = jax.tree_util.tree_leaves(values)
    return any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)


def as_numpy(name: str, value) -> np.ndarray:
    """Concrete float array, or a clear ``ValueError`` for non-numeric input."""
    if isinstance(value, (str, bytes)):
        raise TypeError(f"{name}: expected a numeric array, got {type(value).__name__}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"{name}: expected a numeric array, got {type(value).__name__} ({exc})"
        ) from None
    return arr


def check_finite(name: str, value) -> None:
    """Raise when the array holds NaN or infinity, naming the first bad index."""
    if is_traced(value):
        return
    arr = as_numpy(name, value)
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}: contains NaN or infinity (first at index {idx})")


def check_trailing_shape(name: str, value, trailing: tuple[int, ...], min_leading: int = 0) -> None:
    """Raise unless ``value.shape`` ends in ``trailing`` (``-1`` matches any size)."""
    shape = np.shape(value)
    k = len(trailing)
    ok = len(shape) >= k + min_leading and all(
        want == -1 or got == want
        for got, want in zip(shape[len(shape) - k :], trailing, strict=True)
    )
    if not ok:
        pretty = ", ".join("N" if t == -1 else str(t) for t in trailing)
        lead = "..., " * (min_leading > 0) + ("N, " * min_leading)
        raise ValueError(f"{name}: expected shape ({lead}{pretty}), got {tuple(shape)}")


# |R^T R - I|, |det R - 1| and bottom-row error tolerated as rounding (6-digit or float32 files)
POSE_TOL = 1e-3


def _det3(R: np.ndarray) -> np.ndarray:
    """Determinants of ``(..., 3, 3)`` matrices by the cofactor formula (numpy's LAPACK ``det``
    costs a call per matrix)."""
    return (
        R[..., 0, 0] * (R[..., 1, 1] * R[..., 2, 2] - R[..., 1, 2] * R[..., 2, 1])
        - R[..., 0, 1] * (R[..., 1, 0] * R[..., 2, 2] - R[..., 1, 2] * R[..., 2, 0])
        + R[..., 0, 2] * (R[..., 1, 0] * R[..., 2, 1] - R[..., 1, 1] * R[..., 2, 0])
    )


def _orthonormality_defect(flat: np.ndarray) -> np.ndarray:
    """``max |R^T R - I|`` of each pose ``(n, 16)`` (row-major 4x4), from the 6 dot products of
    the rotation's columns, on strided column views (an einsum over ``(n, 3, 3)`` stacks: 7.4 ms
    for 20000 poses; these 0.4 ms)."""
    R = [[flat[:, 4 * k + i] for i in range(3)] for k in range(3)]  # strided views, no copies
    out = np.zeros(flat.shape[0])
    for i in range(3):
        for j in range(i, 3):
            dot = R[0][i] * R[0][j] + R[1][i] * R[1][j] + R[2][i] * R[2][j]
            np.maximum(out, np.abs(dot - 1.0 if i == j else dot), out=out)
    return out


def _pose_defects(name: str, T, min_count: int | None, tol: float):
    """Shape, finiteness, count and rigidity checks shared by :func:`check_poses` and
    :func:`rigid_poses`; returns the poses as a float64 numpy array and each pose's defect
    ``max(|R^T R - I|, |bottom row - [0, 0, 0, 1]|)``."""
    if isinstance(T, (str, bytes)):
        raise TypeError(f"{name}: expected an array of 4x4 poses, got {type(T).__name__}")
    arr = as_numpy(name, T)
    check_trailing_shape(name, arr, (4, 4), min_leading=0 if min_count is None else 1)
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}: contains NaN or infinity (first at index {idx})")
    if min_count is not None and arr.shape[-3] < min_count:
        raise ValueError(f"{name}: need at least {min_count} poses, got {arr.shape[-3]}")
    if arr.size == 0:
        return arr, np.zeros(arr.shape[:-2])
    # On the flat (n, 16) rows: numpy loops over tiny (3, 3) stacks slowly (a 1000 x 20 batch's
    # checks took 12 ms per array; 2 ms so).
    flat = arr.reshape(-1, 16)
    orth = _orthonormality_defect(flat).reshape(arr.shape[:-2])
    det = _det3(arr.reshape(-1, 4, 4)[:, :3, :3]).reshape(arr.shape[:-2])
    # Column by column: numpy's max over a minor axis of 4 cost 1 ms for 20000 poses, these 0.1.
    bottom = np.abs(flat[:, 15] - 1.0)
    for k in range(12, 15):
        np.maximum(bottom, np.abs(flat[:, k]), out=bottom)
    bottom = bottom.reshape(arr.shape[:-2])
    bad = (orth > tol) | (det <= 0) | (np.abs(det - 1.0) > tol) | (bottom > tol)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        if bottom[idx] > tol:
            row = ", ".join(f"{v:.6g}" for v in arr[idx][3])
            why = f"bottom row is [{row}], not [0, 0, 0, 1]"
        elif det[idx] <= 0:
            why = f"rotation block is a reflection or singular (det = {det[idx]:.6f})"
        else:
            why = (
                f"rotation block is not orthonormal with det +1 (|R^T R - I| = {orth[idx]:.2e}, "
                f"det = {det[idx]:.6f}; tolerance {tol:g})"
            )
        at = f"[{', '.join(map(str, idx))}]" if idx else ""
        raise ValueError(f"{name}{at}: not a rigid transform: {why}")
    return arr, np.maximum(orth, bottom)


def check_poses(name: str, T, min_count: int | None = None, tol: float = POSE_TOL) -> None:
    """Raise unless ``T`` is an array of rigid transforms ``(..., 4, 4)``: finite, rotation block
    orthonormal with det +1 and bottom row ``[0, 0, 0, 1]`` within ``tol`` (rounding of 6-digit or
    float32 poses passes); at least ``min_count`` of them along the second-to-last batch axis when
    given. Callers that go on to use the poses should prefer :func:`rigid_poses`, which also
    projects them onto SE(3)."""
    if is_traced(T):
        check_trailing_shape(name, T, (4, 4), min_leading=0 if min_count is None else 1)
        return
    _pose_defects(name, T, min_count, tol)


def nearest_rigid(T: np.ndarray) -> np.ndarray:
    """Numpy: each ``(..., 4, 4)`` pose with its rotation block replaced by the nearest rotation
    (Frobenius; SVD polar factor with the sign fixed so det = +1) and its bottom row set to
    ``[0, 0, 0, 1]``. Eager only (batched LAPACK through numpy, never traced)."""
    T = np.array(T, dtype=np.float64, copy=True)
    if T.size == 0:
        return T
    U, _, Vt = np.linalg.svd(T[..., :3, :3])
    d = np.sign(np.linalg.det(U @ Vt))
    U[..., :, 2] *= d[..., None]
    T[..., :3, :3] = U @ Vt
    T[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    return T


def _newton_snap(T):
    """Newton's polar iteration on each rotation block of float64 ``T``, bottom rows set (see
    :func:`snap_traced`)."""
    import jax.numpy as jnp

    R = T[..., :3, :3]
    det = jnp.sum(R[..., 0, :] * jnp.cross(R[..., 1, :], R[..., 2, :]), -1)
    near = jnp.abs(det - 1.0) < 0.1
    Rk = jnp.where(near[..., None, None], R, jnp.eye(3, dtype=R.dtype))  # double where
    for _ in range(3):
        r0, r1, r2 = Rk[..., 0, :], Rk[..., 1, :], Rk[..., 2, :]
        cof = jnp.stack([jnp.cross(r1, r2), jnp.cross(r2, r0), jnp.cross(r0, r1)], -2)
        d = jnp.sum(r0 * cof[..., 0, :], -1)
        Rk = 0.5 * (Rk + cof / d[..., None, None])
    R = jnp.where(near[..., None, None], Rk, R)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], T.dtype), (*T.shape[:-2], 1, 4))
    return jnp.concatenate([jnp.concatenate([R, T[..., :3, 3:]], -1), bottom], -2)


@jax.custom_jvp
def snap_traced(T):
    """JAX: each ``(..., 4, 4)`` pose with its rotation block replaced by its polar factor (the
    nearest rotation, as :func:`nearest_rigid`) and its bottom row set to ``[0, 0, 0, 1]``, for
    traced inputs (jit/vmap/grad), where :func:`nearest_rigid`'s numpy SVD cannot run.

    Newton's polar iteration ``R <- (R + R^-T) / 2``: quadratic, so 3 steps take a defect of 1e-3
    (:data:`POSE_TOL`) to round-off. It runs only where some pose of the stack is off SE(3) by more
    than round-off (``|R^T R - I| > 1e-13`` or a bottom row; a branch, except under a caller's
    ``vmap``): on rigid data the check is all it costs (a 1000 x 20 stack: 2.8 -> 0.5 ms). Blocks
    far from a rotation (``|det - 1| > 0.1``: the eager check refuses them) are left as they are.
    Returned in float64, as the eager path converts (float32 poses under jit failed in the solvers'
    loops, whose carried states mixed float32 data with float64 constants).

    Derivative: the projection's at the snapped pose, ``dR -> R skew(R^T dR)``, translation as is,
    none for the bottom row (exact at a rotation, within the defect elsewhere), so ``jax.grad`` with
    respect to a pose's 16 entries is the derivative of the eager call, also along directions that
    leave SE(3); on-manifold tangents ``T hat(xi)`` pass unchanged."""
    import jax.numpy as jnp

    T = jnp.asarray(T, jnp.float64)
    R = T[..., :3, :3]
    # R^T R - I as elementwise sums (a batched 3x3 dot is slow on CPU)
    gram = sum(R[..., k, :, None] * R[..., k, None, :] for k in range(3)) - jnp.eye(
        3, dtype=T.dtype
    )
    unit_row = jnp.array([0.0, 0.0, 0.0, 1.0], T.dtype)
    off = (jnp.max(jnp.abs(gram), initial=0.0) > 1e-13) | jnp.any(T[..., 3, :] != unit_row)
    return jax.lax.cond(off, _newton_snap, lambda T: T, T)


@snap_traced.defjvp
def _snap_traced_jvp(primals, tangents):
    import jax.numpy as jnp

    (T,), (dT,) = primals, tangents
    out = snap_traced(T)
    dT = jnp.asarray(dT, out.dtype)
    R = out[..., :3, :3]
    M = jnp.swapaxes(R, -1, -2) @ dT[..., :3, :3]
    dR = R @ (0.5 * (M - jnp.swapaxes(M, -1, -2)))
    top = jnp.concatenate([dR, dT[..., :3, 3:]], -1)
    return out, jnp.concatenate([top, jnp.zeros_like(dT[..., 3:, :])], -2)


def rigid_poses(name: str, T, *, tol: float = POSE_TOL, min_count: int | None = None):
    """Validate poses at the Python boundary and snap them onto SE(3).

    Accepts nested lists, ints, float32 or float64 arrays of shape ``(..., 4, 4)``; returns
    ``(T_fixed, max_correction)``: float64 numpy poses whose rotation blocks are the nearest
    rotations (polar projection) and bottom rows exactly ``[0, 0, 0, 1]``, and the largest Frobenius
    norm of ``T_fixed - T`` over the poses (0.0 for exact input; about 1e-6 for poses printed to 6
    digits or stored in float32). Inside a JAX transformation (tracers) only the shape is checked
    and the poses are snapped by :func:`snap_traced` (``(T_snapped, 0.0)``), so a jitted call
    answers as the eager one.

    Raises:
        TypeError: for a string or other non-array input.
        ValueError: naming ``name``, the first bad index and the defect: wrong shape, NaN/inf, fewer
            than ``min_count`` poses, a bottom row, ``|det R - 1|`` or ``|R^T R - I|`` beyond
            ``tol``, or a reflection.
    """
    if is_traced(T):
        check_trailing_shape(name, T, (4, 4), min_leading=0 if min_count is None else 1)
        return snap_traced(T), 0.0
    arr, defect = _pose_defects(name, T, min_count, tol)
    # Poses already rigid to round-off are kept as they are (the SVD would change them by ~1e-16
    # only, at a LAPACK call per pose); the others are projected.
    off = defect > 1e-13
    if not off.any():
        return arr, 0.0
    fixed = arr.copy()
    fixed[off] = nearest_rigid(arr[off])
    corr = float(np.sqrt(np.sum((fixed[off] - arr[off]) ** 2, axis=(-2, -1))).max())
    return fixed, corr


def check_points(name: str, P, min_count: int = 1) -> None:
    """Raise unless ``P`` is ``(..., N, 3)``, finite, with ``N >= min_count``."""
    check_trailing_shape(name, P, (-1, 3))
    if is_traced(P):
        return
    check_finite(name, P)
    n = np.shape(P)[-2]
    if n < min_count:
        raise ValueError(f"{name}: need at least {min_count} points, got {n}")


def check_positive(name: str, value, *, allow_zero: bool = False) -> None:
    """Raise unless the scalar ``value`` is finite and ``> 0`` (``>= 0`` with ``allow_zero``);
    skipped for tracers."""
    if is_traced(value):
        return
    if isinstance(value, (str, bytes, bool)) or np.ndim(value) != 0:
        raise TypeError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number, got {value!r}") from None
    ok = np.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        what = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be {what} and finite, got {v:g}")


def check_int(name: str, value, minimum: int | None = None) -> int:
    """The integer ``value`` (a Python or numpy integer, not a bool or float), at least
    ``minimum`` when given; otherwise a ``TypeError``/``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if minimum is not None and v < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {v}")
    return v


def check_rank_tol(name: str, value) -> None:
    """A relative rank threshold must be finite and in ``(0, 1)``; skipped for tracers."""
    if is_traced(value):
        return
    check_positive(name, value)
    if not float(value) < 1.0:
        raise ValueError(f"{name} must be in (0, 1), got {float(value):g}")
