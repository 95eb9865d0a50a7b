"""Cube-corner work object from points on three faces (docs/geometry.md, 'Cube corner'), refined as
one rigid frame."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _linalg as la
from ..lie import _se3 as se3
from ..solve import _status
from ..solve._least_squares import least_squares
from ..solve._manifold import Pose
from ..solve._result import Statistics
from . import _common as common, _plane
from ._frame import FrameFit


def _core(pa, pb, pc, sigma):
    faces = (pa, pb, pc)
    normals, offsets, codes = [], [], []
    for k, P in enumerate(faces):
        others = jnp.concatenate([faces[j] for j in range(3) if j != k])
        c, n, lam = _plane.closed_form(P)
        code = jnp.where(
            lam[1] <= 1e-10 * jnp.maximum(lam[2], 1e-300), _status.DEGENERATE, _status.OK
        )
        # Orient inward: the other faces' points lie on the positive side of this face.
        n = jnp.where(jnp.dot(jnp.mean(others, 0) - c, n) < 0, -n, n)
        normals.append(n)
        offsets.append(jnp.dot(n, c))
        codes.append(code)
    N = jnp.stack(normals)  # rows n_k^T
    h = jnp.stack(offsets)
    detN = la.det3(N)
    corner0 = la.lstsq_ad(jnp.where(jnp.abs(detN) > 1e-3, N, jnp.eye(3)), h)
    R0 = la.nearest_rotation(N.T)
    T0 = jax.lax.stop_gradient(se3.from_rt(R0, corner0))
    cosines = jnp.abs(jnp.array([N[0] @ N[1], N[0] @ N[2], N[1] @ N[2]]))
    ortho = jnp.max(jnp.arcsin(jnp.clip(cosines, 0.0, 1.0)))
    w = 1.0 if sigma is None else 1.0 / sigma

    def residual(x, data):
        Ti = se3.inverse(x["T"].T)
        return w * jnp.concatenate([se3.apply(Ti, P)[:, k] for k, P in enumerate(data)])

    # Gauss-Newton: the closed-form start is at noise level, so no damping is needed.
    sol = least_squares(
        residual,
        {"T": Pose(T0)},
        faces,
        method="gn",
        recentre=0,
        max_steps=20,
        noise="estimate" if sigma is None else "known",
    )
    T = sol.x["T"]
    r = sol.residuals / w
    gap = jnp.sqrt(jnp.mean((N @ T[:3, 3] - h) ** 2))
    # Faces nearly parallel, or given in left-handed order (det < 0): no consistent corner frame.
    bad = (jnp.abs(detN) < 0.5) | (detN < 0)
    code = common.combine_status(
        common.nonfinite_status(pa, pb, pc),
        *codes,
        jnp.where(bad, _status.DEGENERATE, _status.OK),
        sol.status_code,
    )
    s2 = sol.noise_variance * (1.0 if sigma is None else sigma**2)
    values = dict(T=T, residual_rms=jnp.sqrt(jnp.mean(r * r)), orthogonality_error=ortho, gap=gap)
    return values, Statistics.of(sol, status_code=code, noise_variance=s2)


_core_jit = jax.jit(_core)


def fit_cube_corner(
    points_a: Float[Array, "... N 3"],
    points_b: Float[Array, "... M 3"],
    points_c: Float[Array, "... K 3"],
    *,
    sigma: float | None = None,
    unit: str = "",
) -> FrameFit:
    """Frame at a cube corner from points on its three faces.

    The faces ``a, b, c`` become the planes ``x = 0, y = 0, z = 0`` of the returned frame, whose
    axes point into the cube (along the edges), so ``(a, b, c)`` must be given in right-handed
    order. Three plane fits, the corner ``N p = h`` and the nearest rotation to the normals start a
    joint LM over the frame (faces orthogonal by construction) with point-to-face distances as
    residuals.

    Returns:
        :class:`FrameFit` (``T`` = ``T_data_corner``, 6x6 right-perturbation covariance;
        ``orthogonality_error``: largest non-orthogonality of the raw normals; ``gap``: RMS offset
        of the raw planes at the fitted corner).

    Raises:
        ValueError: eagerly, for bad shapes, NaN/inf, fewer than 3 points per face, collinear face
        points, (nearly) parallel faces, or faces in left-handed order.
    """
    common.check_sigma("fit_cube_corner", sigma)
    eager = True
    for name, P in (("points_a", points_a), ("points_b", points_b), ("points_c", points_c)):
        eager = common.check_points(f"fit_cube_corner {name}", P, 3) and eager
    if eager:
        faces = [np.asarray(p, np.float64) for p in (points_a, points_b, points_c)]
        batches = [f.shape[:-2] for f in faces]
        for k in (1, 2):
            if batches[k] != batches[0]:
                raise ValueError(
                    f"fit_cube_corner: points_a and points_{'abc'[k]} have different batch "
                    f"shapes: {batches[0]} and {batches[k]}"
                )
        normals = []
        for k, P in enumerate(faces):
            c, lam, V = common.principal_axes(P)
            if np.any(lam[..., 1] <= 1e-10 * np.maximum(lam[..., 2], 1e-300)):
                raise ValueError(
                    f"fit_cube_corner points_{'abc'[k]}: the face's points are collinear"
                )
            n = V[..., :, 0]
            others = np.concatenate([faces[j] for j in range(3) if j != k], axis=-2).mean(axis=-2)
            s = np.sign(np.sum((others - c) * n, axis=-1, keepdims=True))
            normals.append(n * np.where(s == 0, 1.0, s))
        det = np.linalg.det(np.stack(normals, axis=-2))
        if np.any(np.abs(det) < 0.5):
            raise ValueError(
                "fit_cube_corner: two faces are (nearly) parallel"
                + common.first_bad(np.abs(det) < 0.5)
            )
        if np.any(det < 0):
            raise ValueError(
                "fit_cube_corner: faces given in left-handed order (a, b, c must be the "
                "x, y, z faces): swap two faces" + common.first_bad(det < 0)
            )

    def f64(a):
        return jnp.asarray(a, jnp.float64)

    values, stats = common.batched(
        lambda a, b, c: _core_jit(a, b, c, sigma),
        (f64(points_a), f64(points_b), f64(points_c)),
        (2, 2, 2),
        ("fit_cube_corner points_a", "points_b", "points_c"),
    )
    res = FrameFit(**values, **stats._asdict(), method="cube-corner", unit=unit)
    return common.raise_if_bad(
        res,
        "fit_cube_corner",
        {
            _status.DEGENERATE: (
                "faces are collinear, (nearly) parallel, or given in left-handed order "
                "(swap two faces)"
            ),
        },
        eager,
    )
