"""Shared pieces of the geometric fits: unit-vector charts, covariance from a residual Jacobian,
batching over leading dimensions, eager status checks."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _checks
from ..solve import _status
from ..solve._covariance import covariance_from_information


def normalize(v: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    return v / jnp.linalg.norm(v, axis=-1, keepdims=True)


def perp_basis(u: Float[Array, " 3"]) -> tuple[Array, Array]:
    """Two unit vectors ``e1, e2`` with ``(u, e1, e2)`` right-handed orthonormal.

    Piecewise smooth in ``u`` (it picks the coordinate axis least aligned with ``u``); used for
    chart bases, which are held constant while differentiating.
    """
    a = jnp.abs(u)
    ref = jnp.where(
        (a[0] <= a[1]) & (a[0] <= a[2]),
        jnp.array([1.0, 0.0, 0.0]),
        jnp.where(a[1] <= a[2], jnp.array([0.0, 1.0, 0.0]), jnp.array([0.0, 0.0, 1.0])),
    )
    e1 = normalize(jnp.cross(u, ref))
    e2 = jnp.cross(u, e1)
    return e1, e2


def chart_unit(u: Array, e1: Array, e2: Array, ab: Float[Array, " 2"]) -> Array:
    """Unit vector ``normalize(u + a e1 + b e2)``: a 2-parameter chart of the sphere around
    ``u``."""
    return normalize(u + ab[0] * e1 + ab[1] * e2)


def perp_pair(u: Array, e1: Array) -> tuple[Array, Array]:
    """An orthonormal pair spanning the plane perpendicular to ``u`` (``e1`` projected, then
    ``u x e1``): smooth in ``u`` for fixed ``e1`` near the chart centre."""
    f1 = normalize(e1 - jnp.dot(e1, u) * u)
    return f1, jnp.cross(u, f1)


def chart_covariance(basis: Float[Array, "... 2 3"], cov2: Float[Array, "... 2 2"]) -> Array:
    """``(..., 3, 3)`` covariance ``E^T S E`` of a unit vector (or point) perturbed in the chart
    ``basis = E`` (rows ``e1, e2``) with chart covariance ``cov2 = S``: rank 2."""
    return jnp.einsum("...ki,...kl,...lj->...ij", basis, cov2, basis)


def tilt_std_deg(cov) -> tuple[float, float]:
    """Principal 1-sigma (degrees, larger first) of a unit vector's chart, the leading ``2 x 2``
    block of ``cov`` (one concrete problem); ``inf`` where that block is not finite."""
    block = np.asarray(cov)[:2, :2]
    if not np.all(np.isfinite(block)):
        return float("inf"), float("inf")
    ang = np.degrees(np.sqrt(np.linalg.eigvalsh(block).clip(0)))
    return float(ang[1]), float(ang[0])


def gauss_covariance(J: Float[Array, "m p"], s2, rank_tol: float = 1e-9):
    """``s^2 (J^T J)^-1`` with the driver's conventions: pseudo-inverse over the determined
    eigen-directions, ``inf`` variance on parameters that touch an undetermined one.

    Returns ``(cov, std, rank, condition, info)``.
    """
    info = J.T @ J
    cov, std, rank, condition = covariance_from_information(info, s2, rank_tol)
    return cov, std, rank, condition, info


def noise_variance(r: Array, n_params: int, sigma) -> Array:
    """``s^2``: the known ``sigma**2`` when given, else ``|r|^2 / (m - p)``; ``inf`` when
    ``m <= p`` (an exactly determined fit has no residual to estimate the noise from)."""
    if sigma is not None:
        return jnp.asarray(sigma, dtype=r.dtype) ** 2
    m = r.size
    if m <= n_params:
        return jnp.full((), jnp.inf, r.dtype)
    return jnp.sum(r * r) / (m - n_params)


def combine_status(*codes) -> Array:
    """First non-OK code in order of precedence (non-finite, degenerate, then the rest)."""
    codes = [jnp.asarray(c, jnp.int32) for c in codes]
    out = jnp.asarray(_status.OK, jnp.int32)
    for c in reversed(codes):
        out = jnp.where(c != _status.OK, c, out)
    return out


def nonfinite_status(*arrays) -> Array:
    ok = jnp.asarray(True)
    for a in arrays:
        ok = ok & jnp.all(jnp.isfinite(a))
    return jnp.where(ok, _status.OK, _status.NONFINITE).astype(jnp.int32)


def batched(
    core: Callable,
    arrays: tuple,
    event_ndims: tuple[int, ...],
    names: tuple[str, ...] | None = None,
):
    """Apply ``core`` (one problem) over the leading batch dimensions of ``arrays``.

    ``event_ndims[k]`` is the number of trailing dimensions of one problem's ``arrays[k]`` (``None``
    entries in ``arrays`` are passed through unbatched). Batch shapes must agree; ``names`` label
    the arrays in the error.
    """
    batch, first = None, None
    for k, (a, nd) in enumerate(zip(arrays, event_ndims, strict=False)):
        if a is None:
            continue
        b = tuple(jnp.shape(a)[: jnp.ndim(a) - nd])
        if batch is None:
            batch, first = b, k
        elif b != batch:
            which = "inputs" if names is None else f"{names[first]} and {names[k]}"
            raise ValueError(f"{which} have different batch shapes: {batch} and {b}")
    if not batch:
        return core(*arrays)
    flat = [
        None if a is None else jnp.reshape(a, (-1, *jnp.shape(a)[len(batch) :])) for a in arrays
    ]
    axes = [None if a is None else 0 for a in flat]
    out = jax.vmap(core, in_axes=axes)(*flat)
    return jax.tree_util.tree_map(lambda x: jnp.reshape(x, (*batch, *jnp.shape(x)[1:])), out)


def raise_if_bad(result, what: str, messages: dict[int, str] | None = None, eager: bool = True):
    """Eagerly raise ``ValueError`` for degenerate/non-finite results (not for MAX_STEPS or rank
    warnings, which stay in ``status``). ``messages`` overrides the text per status code."""
    if not eager:
        return result
    code = np.asarray(result.status_code)
    for bad in (_status.NONFINITE, _status.DEGENERATE, _status.TOO_FEW):
        if np.any(code == bad):
            text = (messages or {}).get(bad, _status.message(bad))
            idx = (
                ""
                if code.ndim == 0
                else f" (batch index {tuple(int(i) for i in np.argwhere(code == bad)[0])})"
            )
            raise ValueError(f"{what}: {text}{idx}")
    return result


def check_points(name: str, P, min_count: int) -> bool:
    """Validate ``(..., N, 3)`` points eagerly; return True when running eagerly (not traced).
    The point count is static, so too few points raise even under ``jit``."""
    _checks.check_trailing_shape(name, P, (-1, 3))
    n = np.shape(P)[-2]
    if n < min_count:
        raise ValueError(f"{name}: need at least {min_count} points, got {n}")
    if _checks.is_traced(P):
        return False
    _checks.check_finite(name, P)
    coincident = point_spread(P) <= 1e-9 * (
        1.0 + np.max(np.abs(np.asarray(P, np.float64)), axis=(-2, -1))
    )
    if n >= 2 and np.any(coincident):
        raise ValueError(f"{name}: all points coincide (no spread to fit)" + first_bad(coincident))
    return True


def point_spread(P) -> np.ndarray:
    """Numpy: largest distance of concrete ``(..., N, 3)`` points from their centroid."""
    P = np.asarray(P, np.float64)
    return np.sqrt(np.max(np.sum((P - P.mean(axis=-2, keepdims=True)) ** 2, -1), axis=-1))


def scatter_eigenvalues(P) -> np.ndarray:
    """Ascending eigenvalues of the centred scatter of concrete ``(..., N, 3)`` points (numpy), for
    eager degeneracy checks before anything is compiled."""
    P = np.asarray(P, np.float64)
    q = P - P.mean(axis=-2, keepdims=True)
    return np.linalg.eigvalsh(np.swapaxes(q, -1, -2) @ q)


def principal_axes(P) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Numpy centroid, ascending scatter eigenvalues and eigenvectors (columns) of ``(..., N,
    3)``."""
    P = np.asarray(P, np.float64)
    c = P.mean(axis=-2, keepdims=True)
    q = P - c
    lam, V = np.linalg.eigh(np.swapaxes(q, -1, -2) @ q)
    return c[..., 0, :], lam, V


def first_bad(mask) -> str:
    mask = np.asarray(mask)
    if mask.ndim == 0:
        return ""
    return f" (batch index {tuple(int(i) for i in np.argwhere(mask)[0])})"


def check_sigma(fn: str, sigma, name: str = "sigma") -> None:
    """A known noise level must be positive and finite (``None``: estimate it); eager only."""
    if sigma is not None:
        _checks.check_positive(f"{fn}: {name}", sigma)


def check_direction(fn: str, name: str, v) -> None:
    """An optional ``(3,)`` direction (hint): the shape always, finite and nonzero when concrete."""
    if v is None:
        return
    if np.shape(v) != (3,):
        raise ValueError(f"{fn}: {name} must be a (3,) direction, got shape {np.shape(v)}")
    if _checks.is_traced(v):
        return
    arr = _checks.as_numpy(f"{fn}: {name}", v)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{fn}: {name} contains NaN or infinity: {arr.tolist()}")
    if not np.linalg.norm(arr) > 0:
        raise ValueError(f"{fn}: {name} is the zero vector: it gives no direction")
