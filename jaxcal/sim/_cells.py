"""Simulated calibration cells with ground truth: robot-world (AX=YB) and two-robot (AXB=YCZ).

Sensor readings are the only noisy quantities (robot forward kinematics are exact), with the noise
model the solvers' residuals assume: ``R_meas = R Exp(d_phi)``, ``t_meas = t + d_t``, ``d_phi`` and
``d_t`` zero-mean Gaussian with standard deviation ``noise_rotation`` (rad) and
``noise_translation`` (length) per component. Lengths are in ``unit`` (default millimetres);
``scale`` is the number of units in one metre. Every generator takes an explicit ``jax.random`` key
and a ``batch`` shape of independent cells, and is jit/vmap friendly (sizes are static).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ..lie import _se3 as se3, _so3 as so3

__all__ = [
    "RobotWorldCell",
    "robot_world_cell",
    "MultiRobotCell",
    "multi_robot_cell",
    "sensor_noise",
    "view_poses",
]


def _random_rotations(key, shape, max_angle=None):
    """Uniform rotations, or angle uniform in ``[0, max_angle]`` about a uniform axis."""
    if max_angle is None:
        return so3.random_matrix(key, shape)
    k1, k2 = jax.random.split(key)
    axis = jax.random.normal(k1, (*shape, 3))
    axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    ang = jax.random.uniform(k2, shape, minval=0.0, maxval=max_angle)
    return so3.exp_matrix(axis * ang[..., None])


def _random_poses(key, shape, rotation_max_angle, t_low, t_high):
    k1, k2 = jax.random.split(key)
    R = _random_rotations(k1, shape, rotation_max_angle)
    t = jax.random.uniform(k2, (*shape, 3), minval=jnp.asarray(t_low), maxval=jnp.asarray(t_high))
    return se3.from_rt(R, t)


def view_poses(
    key, n: int, standoff: float, max_tilt: float = np.radians(40.0)
) -> Float[Array, "n 4 4"]:
    """``T_sensor_object`` poses of an object in front of a sensor looking along its ``+z``.

    The object sits at ``0.7 .. 1.3 x standoff`` along the axis, up to ``0.2 x standoff`` off it,
    facing the sensor (its ``z`` towards the sensor) tilted by up to ``max_tilt`` about a random
    axis and spun freely about the viewing axis.
    """
    k1, k2, k3, k4 = jax.random.split(key, 4)
    depth = jax.random.uniform(k1, (n,), minval=0.7 * standoff, maxval=1.3 * standoff)
    lateral = jax.random.uniform(k2, (n, 2), minval=-0.2 * standoff, maxval=0.2 * standoff)
    t = jnp.concatenate([lateral, depth[:, None]], -1)
    facing = jnp.diag(jnp.array([1.0, -1.0, -1.0]))  # 180 deg about x: object z towards the sensor
    spin = jax.random.uniform(k3, (n,), minval=-np.pi, maxval=np.pi)
    R_spin = so3.exp_matrix(spin[:, None] * jnp.array([0.0, 0.0, 1.0]))
    R_tilt = _random_rotations(k4, (n,), max_tilt)
    return se3.from_rt(R_spin @ R_tilt @ facing, t)


def sensor_noise(key, T, noise_rotation: float, noise_translation: float):
    """Apply the sensor noise model ``(R Exp(d_phi), t + d_t)`` to poses ``T``."""
    k1, k2 = jax.random.split(key)
    R, t = se3.to_rt(T)
    dphi = noise_rotation * jax.random.normal(k1, (*T.shape[:-2], 3), T.dtype)
    dt = noise_translation * jax.random.normal(k2, (*T.shape[:-2], 3), T.dtype)
    return se3.from_rt(R @ so3.exp_matrix(dphi), t + dt)


def _batch(gen, key, batch):
    if not batch:
        return gen(key)
    keys = jax.random.split(key, int(np.prod(batch)))
    keys = keys.reshape(*batch, *keys.shape[1:])
    fn = gen
    for _ in batch:
        fn = jax.vmap(fn)
    return fn(keys)


class RobotWorldCell(NamedTuple):
    """A robot, a camera and a calibration target ("world"), with ground truth.

    ``eye_in_hand``: ``X = T_gripper_cam``, ``Y = T_base_world``; ``eye_to_hand``: ``X =
    T_base_cam``, ``Y = T_gripper_world`` (target on the gripper). ``T_cam_world`` is what the
    camera measured (noisy); ``T_cam_world_true`` the noise-free value.
    ``jc.robot_world_hand_eye(cell.T_base_gripper, cell.T_cam_world, setup=cell.setup)`` estimates
    ``X`` and ``Y``.
    """

    T_base_gripper: Float[Array, "... n 4 4"]
    T_cam_world: Float[Array, "... n 4 4"]
    T_cam_world_true: Float[Array, "... n 4 4"]
    X: Float[Array, "... 4 4"]
    Y: Float[Array, "... 4 4"]
    noise_rotation: float
    noise_translation: float
    setup: str
    unit: str


def robot_world_cell(
    key: jax.Array,
    n: int = 20,
    *,
    batch: tuple[int, ...] = (),
    setup: str = "eye_in_hand",
    noise_rotation: float = np.radians(0.1),
    noise_translation: float = 0.5,
    standoff: float = 0.5,
    max_tilt: float = np.radians(40.0),
    scale: float = 1000.0,
    unit: str = "mm",
) -> RobotWorldCell:
    """Simulate ``n`` views of a calibration target by a robot-held (or fixed) camera.

    The target is seen at ``standoff`` metres (times ``scale``), tilted up to ``max_tilt``; the
    robot poses follow from the ground truth. ``X`` has a random rotation and a translation up to
    0.1 m, ``Y`` a random rotation and a translation up to 1 m. Defaults: 0.1 deg / 0.5 mm camera
    noise.
    """
    if setup not in ("eye_in_hand", "eye_to_hand"):
        raise ValueError(f"setup must be 'eye_in_hand' or 'eye_to_hand', got {setup!r}")
    if n < 1:
        raise ValueError(f"n must be positive, got {n}")

    def one(k):
        kx, ky, kv, kn = jax.random.split(k, 4)
        X = _random_poses(kx, (), None, -0.1 * scale, 0.1 * scale)
        Y = _random_poses(ky, (), None, -1.0 * scale, 1.0 * scale)
        C = view_poses(kv, n, standoff * scale, max_tilt)
        H = Y @ se3.inverse(C) @ se3.inverse(X)  # T_base_gripper (eye-in-hand) or its inverse
        G = H if setup == "eye_in_hand" else se3.inverse(H)
        C_meas = sensor_noise(kn, C, noise_rotation, noise_translation)
        return G, C_meas, C, X, Y

    G, C_meas, C, X, Y = _batch(one, key, batch)
    return RobotWorldCell(
        G, C_meas, C, X, Y, float(noise_rotation), float(noise_translation), setup, unit
    )


class MultiRobotCell(NamedTuple):
    """Two robots: a sensor on robot 1 sees a marker on robot 2; ``A_i X B_i = Y C_i Z``.

    ``A = T_base1_flange1`` and ``C = T_base2_flange2`` (exact forward kinematics), ``B =
    T_sensor_marker`` measured (noisy; ``B_true`` noise-free). Truth: ``X = T_flange1_sensor``,
    ``Y = T_base1_base2``, ``Z = T_flange2_marker``. ``group`` labels each measurement: 0 both
    robots moved, 1 robot 1 held still (``A`` fixed), 2 robot 2 held still (``C`` fixed).
    """

    A: Float[Array, "... n 4 4"]
    B: Float[Array, "... n 4 4"]
    C: Float[Array, "... n 4 4"]
    B_true: Float[Array, "... n 4 4"]
    X: Float[Array, "... 4 4"]
    Y: Float[Array, "... 4 4"]
    Z: Float[Array, "... 4 4"]
    group: Int[Array, "... n"]
    noise_rotation: float
    noise_translation: float
    unit: str


def multi_robot_cell(
    key: jax.Array,
    n: int = 30,
    *,
    n_fixed_a: int = 0,
    n_fixed_c: int = 0,
    batch: tuple[int, ...] = (),
    noise_rotation: float = np.radians(0.1),
    noise_translation: float = 0.5,
    standoff: float = 0.4,
    max_tilt: float = np.radians(40.0),
    scale: float = 1000.0,
    unit: str = "mm",
) -> MultiRobotCell:
    """Simulate a two-robot cell: ``n`` measurements where both robots move, then ``n_fixed_a`` with
    robot 1 held at one pose and ``n_fixed_c`` with robot 2 held at one pose (the scripted
    sub-experiments that reduce AXB=YCZ to two AX=YB problems).

    Robot 1's flange moves with random orientation in a 1 m box; the marker is seen at ``standoff``
    metres, tilted up to ``max_tilt``; robot 2's pose follows from the ground truth. ``Y`` puts
    robot 2's base 1.5-2 m away; ``X``, ``Z`` are random rotations with offsets up to 0.1 m.
    """
    if min(n, n_fixed_a, n_fixed_c) < 0 or n + n_fixed_a + n_fixed_c < 1:
        raise ValueError("multi_robot_cell: measurement counts must be >= 0 and not all zero")

    def one(k):
        kx, ky, kz, ka, kb, kr = jax.random.split(k, 6)
        X = _random_poses(kx, (), None, -0.1 * scale, 0.1 * scale)
        Z = _random_poses(kz, (), None, -0.1 * scale, 0.1 * scale)
        Y = _random_poses(
            ky, (), None, jnp.array([1.5, -0.5, -0.2]) * scale, jnp.array([2.0, 0.5, 0.2]) * scale
        )
        total = n + n_fixed_a + n_fixed_c
        A = _random_poses(
            ka,
            (total,),
            None,
            jnp.array([0.0, -0.5, 0.2]) * scale,
            jnp.array([1.0, 0.5, 1.2]) * scale,
        )
        B = view_poses(kb, total, standoff * scale, max_tilt)
        Xi, Zi = se3.inverse(X), se3.inverse(Z)
        Yi = se3.inverse(Y)
        # Robot 1 still for the second block: one A for all of it.
        A = A.at[n : n + n_fixed_a].set(A[n])
        C = Yi @ A @ X @ B @ Zi
        # Robot 2 still for the third block: keep its first C and move robot 1 to match each view.
        s = n + n_fixed_a
        C = C.at[s:].set(C[s])
        A = A.at[s:].set(Y @ C[s:] @ Z @ se3.inverse(B[s:]) @ Xi)
        group = jnp.concatenate(
            [
                jnp.zeros(n, jnp.int32),
                jnp.ones(n_fixed_a, jnp.int32),
                jnp.full(n_fixed_c, 2, jnp.int32),
            ]
        )
        B_meas = sensor_noise(kr, B, noise_rotation, noise_translation)
        return A, B_meas, C, B, X, Y, Z, group

    A, B, C, B_true, X, Y, Z, group = _batch(one, key, batch)
    return MultiRobotCell(
        A, B, C, B_true, X, Y, Z, group, float(noise_rotation), float(noise_translation), unit
    )
