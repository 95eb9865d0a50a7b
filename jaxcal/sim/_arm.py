"""A serial 6-axis arm (standard Denavit-Hartenberg), pose generators and sensor noise models.

Every generator takes an explicit ``jax.random`` key and returns the ground truth with the data.
Lengths are in metres for the built-in arm; scale them for mm problems.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..lie import _se3 as se3, _so3 as so3

__all__ = [
    "SerialArm",
    "ur5",
    "latin_hypercube",
    "random_joint_configurations",
    "random_poses_in_box",
    "perturb_poses",
    "tracker_noise",
]


def _dh_transform(theta, d, a, alpha):
    # Standard DH: Rz(theta) Tz(d) Tx(a) Rx(alpha) (Denavit & Hartenberg 1955).
    ct, st, ca, sa = jnp.cos(theta), jnp.sin(theta), jnp.cos(alpha), jnp.sin(alpha)
    o, one = jnp.zeros_like(theta), jnp.ones_like(theta)
    return jnp.stack(
        [
            jnp.stack([ct, -st * ca, st * sa, a * ct], -1),
            jnp.stack([st, ct * ca, -ct * sa, a * st], -1),
            jnp.stack([o, sa + o, ca + o, d + o], -1),
            jnp.stack([o, o, o, one], -1),
        ],
        -2,
    )


class SerialArm(eqx.Module):
    """A 6-axis serial arm in standard DH form.

    Attributes:
        dh: ``(6, 4)`` rows ``[theta_offset (rad), d, a, alpha (rad)]``.
        joint_lower, joint_upper: ``(6,)`` joint limits (rad).
        T_base_link0: ``(4, 4)`` base mounting transform (identity by default).
    """

    dh: Float[Array, "6 4"]
    joint_lower: Float[Array, " 6"]
    joint_upper: Float[Array, " 6"]
    T_base_link0: Float[Array, "4 4"]

    def forward(self, q: Float[Array, "... 6"]) -> Float[Array, "... 4 4"]:
        """Forward kinematics ``T_base_flange`` for joint angles ``q`` (rad), batched."""
        q = jnp.asarray(q)
        T = jnp.broadcast_to(self.T_base_link0, (*q.shape[:-1], 4, 4))
        for i in range(6):
            th, d, a, al = self.dh[i]
            T = T @ _dh_transform(q[..., i] + th, d, a, al)
        return T

    def with_errors(
        self, key: jax.Array, length_sigma: float = 1e-4, angle_sigma: float = 1e-4
    ) -> SerialArm:
        """The same arm with Gaussian DH-parameter errors (the "real" robot behind a nominal
        model)."""
        k1, k2 = jax.random.split(key)
        noise = jnp.concatenate(
            [
                angle_sigma * jax.random.normal(k1, (6, 1)),
                length_sigma * jax.random.normal(k2, (6, 2)),
                angle_sigma * jax.random.normal(jax.random.fold_in(k1, 1), (6, 1)),
            ],
            -1,
        )
        return eqx.tree_at(lambda arm: arm.dh, self, self.dh + noise)


def ur5() -> SerialArm:
    """A UR5-like arm (published nominal DH parameters, metres)."""
    d = [0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823]
    a = [0.0, -0.425, -0.39225, 0.0, 0.0, 0.0]
    alpha = [jnp.pi / 2, 0.0, 0.0, jnp.pi / 2, -jnp.pi / 2, 0.0]
    dh = jnp.stack([jnp.zeros(6), jnp.array(d), jnp.array(a), jnp.array(alpha)], -1)
    lim = jnp.full(6, 2 * jnp.pi)
    return SerialArm(dh, -lim, lim, jnp.eye(4))


def latin_hypercube(key: jax.Array, n: int, lower, upper) -> Float[Array, "n d"]:
    """``n`` Latin-hypercube samples in the box ``[lower, upper]`` (one sample per stratum and
    axis)."""
    lower, upper = jnp.asarray(lower, float), jnp.asarray(upper, float)
    d = lower.shape[-1]
    k_perm, k_u = jax.random.split(key)
    perms = jax.vmap(lambda k: jax.random.permutation(k, n))(
        jax.random.split(k_perm, d)
    ).T  # (n, d)
    u = (perms + jax.random.uniform(k_u, (n, d))) / n
    return lower + u * (upper - lower)


def random_joint_configurations(
    key: jax.Array, arm: SerialArm, n: int, margin: float = 0.0, lhs: bool = False
):
    """``n`` joint configurations inside the arm's limits (shrunk by ``margin`` rad), uniform or
    LHS."""
    lo, hi = arm.joint_lower + margin, arm.joint_upper - margin
    if lhs:
        return latin_hypercube(key, n, lo, hi)
    return jax.random.uniform(key, (n, 6), minval=lo, maxval=hi)


def random_poses_in_box(
    key: jax.Array, n: int, center, half_extent, max_tilt: float, T_center_rotation=None
) -> Float[Array, "n 4 4"]:
    """``n`` poses with positions uniform in the box ``center ± half_extent`` and orientations
    within ``max_tilt`` rad (uniform axis) of ``T_center_rotation`` (identity by default)."""
    k_p, k_a, k_g = jax.random.split(key, 3)
    center, half_extent = jnp.asarray(center, float), jnp.asarray(half_extent, float)
    p = center + jax.random.uniform(k_p, (n, 3), minval=-1.0, maxval=1.0) * half_extent
    axis = jax.random.normal(k_a, (n, 3))
    axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    ang = jax.random.uniform(k_g, (n,), maxval=max_tilt)
    R0 = jnp.eye(3) if T_center_rotation is None else jnp.asarray(T_center_rotation)[:3, :3]
    return se3.from_rt(R0 @ so3.exp_matrix(axis * ang[:, None]), p)


def perturb_poses(
    key: jax.Array, T: Float[Array, "... 4 4"], rotation_sigma, translation_sigma
) -> Float[Array, "... 4 4"]:
    """Measurement noise on SE(3): ``T @ exp([n_rot, 0]) + [0, n_t]`` with ``n_rot ~ N(0, sigma_r^2
    I)`` (rad, in the pose's own frame) and translation noise ``N(0, diag(sigma_t^2))`` in the
    parent frame. ``translation_sigma`` may be a 3-vector (anisotropic, e.g. a tracker's depth
    axis)."""
    k_r, k_t = jax.random.split(key)
    batch = T.shape[:-2]
    n_rot = jnp.asarray(rotation_sigma) * jax.random.normal(k_r, (*batch, 3))
    n_t = jnp.asarray(translation_sigma) * jax.random.normal(k_t, (*batch, 3))
    R = T[..., :3, :3] @ so3.exp_matrix(n_rot)
    return se3.from_rt(R, T[..., :3, 3] + n_t)


def tracker_noise(
    key: jax.Array,
    T_cam_marker: Float[Array, "... 4 4"],
    lateral_sigma: float,
    depth_sigma: float,
    rotation_sigma: float,
) -> Float[Array, "... 4 4"]:
    """Optical-tracker-like noise: position error larger along the camera's viewing axis (z) than
    across it, plus isotropic rotation noise on SO(3)."""
    return perturb_poses(
        key, T_cam_marker, rotation_sigma, jnp.array([lateral_sigma, lateral_sigma, depth_sigma])
    )
