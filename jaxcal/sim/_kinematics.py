"""Simulated robots for kinematic calibration: nominal models with random parameter errors, joint
configurations inside the limits, 6-D tracker / 3-D point / camera measurements with noise, and
plane-contact scenes. Every generator takes an explicit ``jax.random`` key; the ground truth comes
back with the data."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..kinematics._model import KinematicModel
from ..lie import _se3 as se3
from ._arm import perturb_poses

__all__ = [
    "robot_with_errors",
    "joint_configurations",
    "tracker_poses",
    "tracker_points",
    "PlaneScene",
    "plane_contacts",
]


def robot_with_errors(
    key: jax.Array,
    model: KinematicModel,
    length_sigma: float,
    angle_sigma: float,
    offset_sigma: float | None = None,
    only=None,
) -> tuple[KinematicModel, jax.Array]:
    """A "real" robot behind a nominal model: Gaussian errors on its parameters.

    DH: ``length_sigma`` on ``d`` and ``a``, ``angle_sigma`` (rad) on ``alpha`` (and Hayati's
    ``beta`` on Hayati joints, whose ``d`` stays nominal), ``offset_sigma`` (default
    ``angle_sigma``) on the joint offsets ``theta_offset``. POE: each joint screw moved by
    ``exp([angle_sigma n_r, length_sigma n_t])``. ``only``: parameter names that get errors (others
    stay nominal; e.g. the identifiable ones, so the truth is unique). Returns ``(true_model,
    errors)`` with ``errors`` ordered as ``model.parameter_names``.
    """
    P = model.n_parameters
    z = jax.random.normal(key, (P,))
    names = model.parameter_names
    offset_sigma = angle_sigma if offset_sigma is None else offset_sigma
    scale = np.zeros(P)
    for i, nm in enumerate(names):
        if model.convention == "poe":
            scale[i] = angle_sigma if nm.split(".")[1].startswith("r") else length_sigma
            continue
        field, j = nm.rstrip("0123456789"), int(nm[len(nm.rstrip("0123456789")) :])
        hay = j in model.hayati
        scale[i] = {
            "theta_offset": offset_sigma,
            "d": 0.0 if hay else length_sigma,
            "a": length_sigma,
            "alpha": angle_sigma,
            "beta": angle_sigma if hay else 0.0,
        }[field]
    if only is not None:
        keep = set(only)
        scale = np.where([nm in keep for nm in names], scale, 0.0)
    e = z * jnp.asarray(scale)
    return model.perturb(e), e


def joint_configurations(
    key: jax.Array, model: KinematicModel, n: int, margin: float = 0.05, span: float = np.pi
) -> jax.Array:
    """``(n, dof)`` configurations uniform within the joint limits shrunk by ``margin`` (rad), and
    within ``+-span`` where a limit is unknown or wider."""
    lo = jnp.maximum(model.lower + margin, -span)
    hi = jnp.minimum(model.upper - margin, span)
    return jax.random.uniform(key, (n, model.n_joints), minval=lo, maxval=hi)


def tracker_poses(
    key: jax.Array,
    true_model: KinematicModel,
    q,
    T_tracker_base,
    T_flange_tool,
    rotation_sigma: float,
    translation_sigma: float,
) -> jax.Array:
    """``(N, 4, 4)`` measured ``T_tracker_tool = T_tracker_base F(q) T_flange_tool`` with tracker
    noise (rotation rad in the tool frame, translation in the tracker frame)."""
    T = jnp.asarray(T_tracker_base) @ true_model.forward(q) @ jnp.asarray(T_flange_tool)
    return perturb_poses(key, T, rotation_sigma, translation_sigma)


def tracker_points(
    key: jax.Array, true_model: KinematicModel, q, T_tracker_base, tool_point, sigma: float
) -> jax.Array:
    """``(N, 3)`` measured reflector positions ``T_tracker_base F(q) tool_point`` plus isotropic
    Gaussian noise ``sigma``."""
    p = se3.apply(jnp.asarray(T_tracker_base) @ true_model.forward(q), jnp.asarray(tool_point))
    return p + sigma * jax.random.normal(key, p.shape)


class PlaneScene(NamedTuple):
    """Plane contacts: ``q`` (N, dof) with the tool point on plane ``labels[i]``; ``planes`` (K, 4)
    ``[n, d]`` with ``n . p = d`` in the base frame; ``tool_point`` (3,) in the flange frame."""

    q: jax.Array
    labels: np.ndarray
    planes: jax.Array
    tool_point: jax.Array


def plane_contacts(
    key: jax.Array,
    true_model: KinematicModel,
    tool_point,
    per_plane: int = 30,
    normals=None,
    sigma: float = 0.0,
    margin: float = 0.05,
    span: float = np.pi,
    max_tries: int = 20,
) -> PlaneScene:
    """Configurations where the true robot's tool point touches ``len(normals)`` planes (default
    three, tilted and mutually non-parallel), found by Newton steps in joint space from random
    configurations (minimum-norm correction of the signed distance). ``sigma`` adds Gaussian noise
    (length) to the contact distance by moving the configuration off the plane. Eager only."""
    tool_point = jnp.asarray(tool_point, jnp.float64)
    if normals is None:
        normals = np.array([[0.0, 0.3, 1.0], [1.0, 0.2, 0.1], [0.1, 1.0, 0.3]])
    normals = np.asarray(normals, np.float64)
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    K = normals.shape[0]

    def point(q):
        return se3.apply(true_model.forward(q), tool_point)

    jac = jax.jit(jax.vmap(jax.jacfwd(point)))
    pts = jax.jit(jax.vmap(point))
    k_q, k_n, key = jax.random.split(key, 3)
    q0 = joint_configurations(k_q, true_model, 200, margin, span)
    centre = np.asarray(pts(q0)).mean(0)
    lo = np.maximum(np.asarray(true_model.lower) + margin, -span)
    hi = np.minimum(np.asarray(true_model.upper) - margin, span)
    qs, labels = [], []
    d_planes = normals @ centre
    for k in range(K):
        n, d = normals[k], d_planes[k]
        got = []
        for t in range(max_tries):
            q = np.asarray(
                joint_configurations(
                    jax.random.fold_in(key, 1000 * k + t), true_model, 4 * per_plane, margin, span
                )
            )
            target = np.zeros(len(q))
            if sigma > 0:
                target = sigma * np.asarray(
                    jax.random.normal(jax.random.fold_in(k_n, 1000 * k + t), (len(q),))
                )
            for _ in range(30):
                f = np.asarray(pts(q)) @ n - d - target
                g = np.einsum("j,ijk->ik", n, np.asarray(jac(q)))
                q = q - (f / np.maximum(np.sum(g * g, 1), 1e-12))[:, None] * g
            f = np.asarray(pts(q)) @ n - d - target
            ok = (np.abs(f) < 1e-11) & np.all((q >= lo) & (q <= hi), 1)
            got += list(q[ok])
            if len(got) >= per_plane:
                break
        if len(got) < per_plane:
            raise ValueError(f"plane_contacts: found only {len(got)} contacts on plane {k}")
        qs += got[:per_plane]
        labels += [k] * per_plane
    planes = jnp.asarray(np.concatenate([normals, d_planes[:, None]], 1))
    return PlaneScene(jnp.asarray(np.stack(qs)), np.asarray(labels), planes, tool_point)
