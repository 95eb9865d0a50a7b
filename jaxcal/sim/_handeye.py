"""Hand-eye (AX = XB) problems with ground truth: robot poses, sensor poses, noise.

Geometry: the sensor looks at a target ``target_distance`` away; every station rotates the sensor
about the target origin (or, eye-to-hand, the target about its own origin in front of the fixed
camera) by a random rotation of up to ``max_angle``, with a small jitter, so the target stays in
view and inter-station rotations reach about ``2 * max_angle`` about well spread axes. Then
``T_base_gripper`` follows from ``G_i X C_i = Y`` exactly, and noise is added to the measurements.
Lengths are metres times ``scale`` (``scale=1000`` gives millimetres).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import _compile
from ..lie import _se3 as se3, _so3 as so3

__all__ = ["HandEyeProblem", "hand_eye_problem", "add_pose_noise"]


class HandEyeProblem(NamedTuple):
    """Measured poses and the truth behind them (leading batch dimensions where ``shape`` was
    given).

    ``T_base_gripper`` and ``T_cam_target`` are the measurements (noisy), ``*_true`` the exact
    poses; ``X`` is ``T_gripper_cam`` (eye-in-hand) or ``T_base_cam`` (eye-to-hand) and ``Y`` is
    ``T_base_target`` or ``T_gripper_target``, so that ``G_i X C_i = Y`` with ``G = T_base_gripper``
    (eye-in-hand) or ``inv(T_base_gripper)`` (eye-to-hand), ``C = T_cam_target``.
    """

    T_base_gripper: jax.Array
    T_cam_target: jax.Array
    X: jax.Array
    Y: jax.Array
    T_base_gripper_true: jax.Array
    T_cam_target_true: jax.Array


def add_pose_noise(key, T, rotation_noise=0.0, translation_noise=0.0):
    """``R <- R Exp(e_R)``, ``t <- t + e_t`` with ``e_R ~ N(0, rotation_noise^2 I)`` (rad, in the
    pose's own frame) and ``e_t ~ N(0, translation_noise^2 I)``: the noise model of ``hand_eye``'s
    maximum-likelihood form."""
    T = jnp.asarray(T)
    k_r, k_t = jax.random.split(key)
    e_r = rotation_noise * jax.random.normal(k_r, T.shape[:-2] + (3,), T.dtype)
    e_t = translation_noise * jax.random.normal(k_t, T.shape[:-2] + (3,), T.dtype)
    R = T[..., :3, :3] @ so3.exp_matrix(e_r)
    return se3.from_rt(R, T[..., :3, 3] + e_t)


def _one(
    key,
    n_poses,
    rotation_noise,
    translation_noise,
    setup,
    robot_rotation_noise,
    robot_translation_noise,
    max_angle,
    target_distance,
    scale,
):
    kx, kxt, ky, kw, kj, kn, kg = jax.random.split(key, 7)
    # Hand-eye transform: uniform rotation (180 degree mounts included), offset up to 0.1 m per
    # axis.
    X = se3.from_rt(
        so3.random_matrix(kx), jax.random.uniform(kxt, (3,), minval=-0.1, maxval=0.1) * scale
    )
    # Nominal sensor pose: target straight ahead at target_distance, facing the camera.
    C0 = se3.from_rt(
        jnp.diag(jnp.array([1.0, -1.0, -1.0])), jnp.array([0.0, 0.0, target_distance * scale])
    )
    # Y: whatever the first nominal station implies (a random base pose of the scene).
    Y = se3.random(ky, (), translation_scale=1.0 * scale)
    # Stations: C_i = C0 Exp(omega_i) rotates about the target origin; plus a small jitter.
    axis = jax.random.normal(kw, (n_poses, 3))
    axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    ang = max_angle * jnp.sqrt(jax.random.uniform(jax.random.fold_in(kw, 1), (n_poses,)))
    rot = se3.from_rt(so3.exp_matrix(axis * ang[:, None]), jnp.zeros((n_poses, 3)))
    jitter = se3.random(kj, (n_poses,), translation_scale=0.02 * scale, max_angle=0.05)
    C = C0 @ rot @ jitter
    Gp = Y @ se3.inverse(C) @ se3.inverse(X)  # the G of G X C = Y
    T_bg = Gp if setup == "eye_in_hand" else se3.inverse(Gp)
    kc, kr = jax.random.split(kn)
    C_meas = add_pose_noise(kc, C, rotation_noise, translation_noise)
    T_bg_meas = add_pose_noise(kr, T_bg, robot_rotation_noise, robot_translation_noise)
    return HandEyeProblem(T_bg_meas, C_meas, X, Y, T_bg, C)


def hand_eye_problem(
    key,
    n_poses: int = 20,
    rotation_noise: float = 0.0,
    translation_noise: float = 0.0,
    *,
    setup: str = "eye_in_hand",
    shape: tuple[int, ...] = (),
    robot_rotation_noise: float = 0.0,
    robot_translation_noise: float = 0.0,
    max_angle: float = 0.8,
    target_distance: float = 0.5,
    scale: float = 1.0,
) -> HandEyeProblem:
    """Random hand-eye problem(s) with ground truth.

    Args:
        key: ``jax.random`` key.
        n_poses: stations per problem.
        rotation_noise, translation_noise: sensor (``T_cam_target``) noise, per-axis standard
            deviations in rad and in length units (see :func:`add_pose_noise`).
        setup: ``"eye_in_hand"`` (camera on the gripper, ``X = T_gripper_cam``, ``Y =
        T_base_target``)
            or ``"eye_to_hand"`` (camera fixed, ``X = T_base_cam``, ``Y = T_gripper_target``).
        shape: leading batch shape (independent problems).
        robot_rotation_noise, robot_translation_noise: the same for ``T_base_gripper``.
        max_angle: largest station rotation about the target (rad).
        target_distance: sensor-to-target distance in metres; ``scale`` multiplies every length.

    Returns:
        :class:`HandEyeProblem`.
    """
    if setup not in ("eye_in_hand", "eye_to_hand"):
        raise ValueError(f"setup must be 'eye_in_hand' or 'eye_to_hand', got {setup!r}")
    if int(n_poses) < 1:
        raise ValueError(f"n_poses must be positive, got {n_poses}")
    shape = tuple(int(s) for s in shape)
    floats = (
        rotation_noise,
        translation_noise,
        robot_rotation_noise,
        robot_translation_noise,
        max_angle,
        target_distance,
        scale,
    )
    return _problems(key, floats, int(n_poses), setup, shape)


def _problems(key, floats, n_poses, setup, shape):
    # One compiled program per (n_poses, setup, shape), the noise levels and lengths traced: run
    # op by op, a first call compiled ~200 small programs (5 s) and every new size as many again.
    rn, tn, rrn, rtn, max_angle, distance, scale = floats

    def fn(k):
        return _one(k, n_poses, rn, tn, setup, rrn, rtn, max_angle, distance, scale)

    if not shape:
        return fn(key)
    keys = jax.random.split(key, math.prod(shape))
    out = jax.vmap(fn)(keys)
    return jax.tree_util.tree_map(lambda a: a.reshape(shape + a.shape[1:]), out)


# A few problems compile with XLA's quick options and are kept on disk (one problem: 2.7 -> 1.4 s
# to compile, then none in a later process; measured, 2-core CPU): every first simulated
# calibration, the demo's included, starts here.
_problems = _compile.jit_by_size(
    _problems,
    lambda key, floats, n_poses, setup, shape: math.prod(shape),
    static_argnames=("n_poses", "setup", "shape"),
    one_problem=lambda args, kwargs: _one_problem(*args),
    name="jaxcal.sim._handeye._problems",
)


def _one_problem(key, floats, n_poses, setup, shape):
    """A few problems one by one (``_compile.jit_by_size``): the batch's keys, each a problem."""
    if not shape:
        return None
    keys = jax.random.split(key, math.prod(shape))
    keys = np.asarray(keys) if keys.dtype == np.uint32 else list(keys)  # typed keys: unstacked
    return shape, [((k, floats, n_poses, setup, ()), {}) for k in keys]
