"""A 6-DOF Stewart-type parallel platform with an eye-in-hand camera, and its non-rigid error
sources.

Setting of the PECNN paper (K. Zhou et al., Rev. Sci. Instrum. 94(6), 2023): a camera on the moving
platform watches a fixed target; poses are drawn by Latin hypercube sampling; pose *changes* form
the training pairs of a learned camera-motion to robot-motion map.

Frames: ``base`` (fixed, z up), ``platform`` (the moving top plate, the "flange"), ``cam`` (camera
on the platform, ``X = T_platform_cam``), ``target`` (fixed in the base frame). Lengths in mm,
angles rad.

Error sources (all pose dependent, so no rigid ``X`` explains the data exactly):
- joint position errors of the 12 spherical/universal joints and leg-length offsets plus a leg
  length scale (lead-screw pitch) error: the controller inverts the *nominal* kinematics, the real
  platform reaches the pose that the *actual* geometry gives for those leg lengths;
- a systematic, pose-dependent camera error (depth scale error and a tilt that grows with the
lateral
  offset of the target in the image) and random camera pose-estimation noise.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _checks
from ..lie import se3, so3
from ..solve import Pose, least_squares
from ._arm import (
    latin_hypercube,
)  # McKay, Beckman & Conover 1979; shared with the serial-arm sampler

__all__ = ["ParallelRobot", "ParallelDataset", "parallel_robot_dataset", "euler_xyz"]


def euler_xyz(angles: Float[Array, "... 3"]) -> Float[Array, "... 3 3"]:
    """Fixed-axis roll-pitch-yaw rotation ``R = Rz(c) @ Ry(b) @ Rx(a)`` for ``angles = (a, b, c)``
    rad."""
    angles = jnp.asarray(angles)
    e = jnp.eye(3, dtype=angles.dtype)
    Rx = so3.exp_matrix(angles[..., 0:1] * e[0])
    Ry = so3.exp_matrix(angles[..., 1:2] * e[1])
    Rz = so3.exp_matrix(angles[..., 2:3] * e[2])
    return Rz @ Ry @ Rx


def _hexagon(radius: float, half_sep_deg: float) -> np.ndarray:
    # Three joint pairs 120 deg apart, each pair split by +-half_sep (the classic 6-6 Stewart
    # layout).
    ang = np.deg2rad(
        np.array([k * 120.0 + s * half_sep_deg for k in range(3) for s in (-1.0, 1.0)])
    )
    return np.stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(6)], axis=1)


class ParallelRobot(eqx.Module):
    """Stewart platform: leg ``i`` joins base joint ``b_i`` (base frame) to platform joint ``p_i``
    (platform frame); its length is ``|t + R p_i - b_i|`` for platform pose ``H = T_base_platform``.

    ``base_joints``/``platform_joints`` (6, 3) mm are the nominal geometry the controller uses;
    ``base_joint_error``/``platform_joint_error`` (6, 3) mm, ``leg_offset`` (6,) mm and
    ``leg_scale`` (6,) (relative, on the stroke from the home length) are the actual deviations.
    ``home`` is the nominal home pose; ``strokes`` = (x, y, z mm, roll, pitch, yaw rad) half-ranges
    around it.
    """

    base_joints: Float[Array, "6 3"]
    platform_joints: Float[Array, "6 3"]
    base_joint_error: Float[Array, "6 3"]
    platform_joint_error: Float[Array, "6 3"]
    leg_offset: Float[Array, " 6"]
    leg_scale: Float[Array, " 6"]
    home: Float[Array, "4 4"]
    strokes: Float[Array, " 6"]

    @classmethod
    def create(
        cls,
        key: jax.Array | None = None,
        *,
        base_radius: float = 250.0,
        platform_radius: float = 150.0,
        home_height: float = 300.0,
        joint_error: float = 0.3,
        leg_offset: float = 0.2,
        leg_scale: float = 1e-3,
        strokes=(50.0, 50.0, 75.0, np.deg2rad(14.0), np.deg2rad(7.0), np.deg2rad(5.0)),
    ) -> ParallelRobot:
        """Nominal 6-6 geometry plus random errors (sd ``joint_error`` mm per joint coordinate,
        ``leg_offset`` mm, relative ``leg_scale``); ``key=None`` gives an error-free robot. Default
        strokes: +-50 mm in x and y, 150 mm total in z, +-14, +-7, +-5 deg."""
        b = jnp.asarray(_hexagon(base_radius, 10.0))
        p = jnp.asarray(
            _hexagon(platform_radius, 50.0)
        )  # rotated pairs give the crossed-leg layout
        if key is None:
            db = jnp.zeros((6, 3))
            dp = jnp.zeros((6, 3))
            dl = jnp.zeros(6)
            ds = jnp.zeros(6)
        else:
            k1, k2, k3, k4 = jax.random.split(key, 4)
            db = joint_error * jax.random.normal(k1, (6, 3))
            dp = joint_error * jax.random.normal(k2, (6, 3))
            dl = leg_offset * jax.random.normal(k3, (6,))
            ds = leg_scale * jax.random.normal(k4, (6,))
        home = se3.from_rt(jnp.eye(3), jnp.array([0.0, 0.0, home_height]))
        return cls(b, p, db, dp, dl, ds, home, jnp.asarray(strokes, jnp.float64))

    def scaled(self, factor: float) -> ParallelRobot:
        """The same robot with every geometric error multiplied by ``factor`` (0 gives an exact
        robot)."""
        return eqx.tree_at(
            lambda r: (r.base_joint_error, r.platform_joint_error, r.leg_offset, r.leg_scale),
            self,
            (
                factor * self.base_joint_error,
                factor * self.platform_joint_error,
                factor * self.leg_offset,
                factor * self.leg_scale,
            ),
        )

    def _legs(self, H, b, p):
        R, t = se3.to_rt(H)
        v = t[..., None, :] + jnp.einsum("...ij,kj->...ki", R, p) - b
        return jnp.sqrt(jnp.sum(v * v, axis=-1))

    def leg_lengths(
        self, H: Float[Array, "... 4 4"], actual: bool = False
    ) -> Float[Array, "... 6"]:
        """Inverse kinematics: leg lengths (mm) for platform poses ``H = T_base_platform``, with the
        nominal geometry (what the controller commands) or the actual one."""
        if actual:
            return self._legs(
                H,
                self.base_joints + self.base_joint_error,
                self.platform_joints + self.platform_joint_error,
            )
        return self._legs(H, self.base_joints, self.platform_joints)

    def forward(
        self, lengths: Float[Array, " 6"], init: Float[Array, "4 4"], steps: int = 8
    ) -> Float[Array, "4 4"]:
        """Forward kinematics of the *actual* geometry: the pose with these leg lengths, solved by
        the foundation driver (Gauss-Newton on the right tangent, six legs for six unknowns, at most
        ``steps`` iterations: quadratic convergence from a start within a few mm)."""

        def resid(x, data):
            robot, lengths = data
            return robot.leg_lengths(x["H"].T, actual=True) - lengths

        sol = least_squares(
            resid,
            {"H": Pose(init)},
            (self, lengths),
            method="gn",
            recentre=0,
            max_steps=steps,
            noise="known",
            rtol=1e-10,
            atol=1e-30,
        )
        return sol.x["H"]  # the solution carries the pose matrix itself

    def reach(self, H_cmd: Float[Array, "... 4 4"]) -> Float[Array, "... 4 4"]:
        """The pose the platform actually reaches when commanded ``H_cmd`` (the controller sets the
        nominal leg lengths, each actuator is off by its offset and scale error)."""
        l_nom = self.leg_lengths(H_cmd)
        l_home = self.leg_lengths(self.home)
        l_act = l_nom + self.leg_offset + self.leg_scale * (l_nom - l_home)
        flat = jax.vmap(self.forward)(l_act.reshape(-1, 6), jnp.reshape(H_cmd, (-1, 4, 4)))
        return flat.reshape(jnp.shape(H_cmd))


class ParallelDataset(NamedTuple):
    """Ground truth and measurements of one simulated PECNN experiment (mm, rad).

    Poses ``(N, 4, 4)``: ``H_cmd`` the commanded (= controller-reported) ``T_base_platform``,
    ``H_true`` the reached one, ``C_true``/``C`` the true/measured ``T_cam_target``; ``X`` the true
    ``T_platform_cam``; ``T_base_target``; ``train_idx``/``test_idx`` the 9:1 pose split.
    Pairs ``(M, 4, 4)`` in the eye-in-hand convention of docs/handeye.md (``A X = X B`` for a rigid
    world): ``A = inv(H_cmd_i) @ H_cmd_j`` (robot motion the controller reports/commands),
    ``B = C_i @ inv(C_j)`` (measured camera motion), ``A_true = inv(H_true_i) @ H_true_j``;
    ``pair_i``/``pair_j`` the pose indices. The network learns ``A = f(B)``.
    """

    H_cmd: Array
    H_true: Array
    C_true: Array
    C: Array
    X: Array
    T_base_target: Array
    train_idx: Array
    test_idx: Array
    A_train: Array
    B_train: Array
    A_true_train: Array
    A_test: Array
    B_test: Array
    A_true_test: Array
    robot: ParallelRobot


def _camera_systematic(C: Array, depth_scale: float, tilt: float) -> Array:
    """Pose-dependent camera bias (left perturbation in the camera frame): the measured depth is
    scaled by ``1 + depth_scale`` with the lateral offset, and the attitude tilts by ``tilt`` rad
    per unit of lateral offset over depth (a lens/intrinsics error of a monocular pose estimate)."""
    R, t = se3.to_rt(C)
    z = t[..., 2:3]
    lateral = t[..., :2] / z
    rot = tilt * jnp.concatenate(
        [lateral[..., 1:2], -lateral[..., 0:1], jnp.zeros_like(z)], axis=-1
    )
    r2 = jnp.sum(lateral**2, axis=-1, keepdims=True)
    t_meas = t * (1.0 + depth_scale * (1.0 + r2))
    return se3.from_rt(so3.exp_matrix(rot) @ R, t_meas)


def parallel_robot_dataset(
    key: jax.Array,
    *,
    robot: ParallelRobot | None = None,
    n_positions: int = 25,
    n_attitudes: int = 40,
    box=(50.0, 30.0, 30.0),
    angles=(np.deg2rad(10.0), np.deg2rad(4.0), np.deg2rad(3.0)),
    test_fraction: float = 0.1,
    nonrigid_scale: float = 1.0,
    camera_noise=(np.deg2rad(0.001), 0.002),
    camera_depth_scale: float = 1e-3,
    camera_tilt: float = 5e-4,
    X: Array | None = None,
    target_distance: float = 300.0,
) -> ParallelDataset:
    """Simulate the PECNN experiment: LHS ``n_positions`` positions in a ``box`` (full widths, mm)
    times LHS ``n_attitudes`` roll/pitch/yaw attitudes of full widths ``angles`` (rad) around the
    home pose; split 9:1 (``test_fraction``) into training and test poses; each split's poses are
    paired with a shuffled copy of themselves, giving as many pose-variation pairs as poses.

    ``nonrigid_scale`` multiplies every non-rigid error (robot geometry errors and the systematic
    camera error); at 0 the robot is exact and only the random camera noise ``camera_noise`` = (rad,
    mm) sd per axis remains, so a rigid ``X`` explains the data up to noise. ``robot=None`` draws
    ``ParallelRobot.create`` errors from ``key``.
    """
    n = n_positions * n_attitudes
    if n_positions < 1 or n_attitudes < 1:
        raise ValueError("parallel_robot_dataset: n_positions and n_attitudes must be >= 1")
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(
            f"parallel_robot_dataset: test_fraction must be in (0, 1), got {test_fraction}"
        )
    n_test = int(round(n * test_fraction))
    if n_test < 2 or n - n_test < 2:
        raise ValueError(
            f"parallel_robot_dataset: {n} poses are too few for a {test_fraction} test split"
        )
    box = np.asarray(box, np.float64)
    angles = np.asarray(angles, np.float64)
    if box.shape != (3,) or angles.shape != (3,) or (box < 0).any() or (angles < 0).any():
        raise ValueError(
            "parallel_robot_dataset: box and angles must be 3 non-negative full widths"
        )
    if nonrigid_scale < 0:
        raise ValueError(
            f"parallel_robot_dataset: nonrigid_scale must be >= 0, got {nonrigid_scale}"
        )
    k_rob, k_sim = jax.random.split(key)
    if robot is None:
        robot = ParallelRobot.create(k_rob)
    strokes = np.asarray(robot.strokes)
    if (box / 2 > strokes[:3]).any() or (angles / 2 > strokes[3:]).any():
        raise ValueError(
            f"parallel_robot_dataset: sampling box exceeds the robot strokes {strokes}"
        )
    if X is None:
        # Camera beside the platform centre looking up (z up) with a small tilt.
        X = se3.from_rt(
            so3.exp_matrix(jnp.array([0.05, -0.03, 0.4])), jnp.array([60.0, -25.0, 40.0])
        )
    _checks.check_poses("X", X)
    f = lambda v: jnp.asarray(v, jnp.float64)  # noqa: E731  (arrays, not static: no recompiles)
    return _simulate(
        k_sim,
        robot.scaled(nonrigid_scale),
        f(X),
        n_positions,
        n_attitudes,
        n_test,
        f(box),
        f(angles),
        f(nonrigid_scale),
        f(camera_noise),
        f(camera_depth_scale),
        f(camera_tilt),
        f(target_distance),
    )


@eqx.filter_jit
def _simulate(
    key,
    robot,
    X,
    n_positions,
    n_attitudes,
    n_test,
    box,
    angles,
    nonrigid_scale,
    camera_noise,
    camera_depth_scale,
    camera_tilt,
    target_distance,
):
    n = n_positions * n_attitudes
    box, angles = jnp.asarray(box), jnp.asarray(angles)
    k_pos, k_att, k_split, k_pair, k_noise = jax.random.split(key, 5)
    pos = latin_hypercube(k_pos, n_positions, -box / 2, box / 2)
    att = latin_hypercube(k_att, n_attitudes, -angles / 2, angles / 2)
    R = jnp.repeat(euler_xyz(att)[None], n_positions, axis=0).reshape(n, 3, 3)
    t = jnp.repeat(pos[:, None], n_attitudes, axis=1).reshape(n, 3)
    H_cmd = robot.home @ se3.from_rt(R, t)
    H_true = robot.reach(H_cmd)
    T_base_target = (
        robot.home
        @ X
        @ se3.from_rt(
            so3.exp_matrix(jnp.array([0.02, 0.01, -0.2])), jnp.array([10.0, -5.0, target_distance])
        )
    )
    C_true = se3.inverse(X) @ se3.inverse(H_true) @ T_base_target
    C_sys = _camera_systematic(
        C_true, nonrigid_scale * camera_depth_scale, nonrigid_scale * camera_tilt
    )
    rot_sd, trans_sd = camera_noise
    noise = jnp.concatenate(
        [
            rot_sd * jax.random.normal(k_noise, (n, 3)),
            trans_sd * jax.random.normal(jax.random.fold_in(k_noise, 1), (n, 3)),
        ],
        axis=1,
    )
    C = se3.retract(C_sys, noise)

    perm = jax.random.permutation(k_split, n)
    test_idx, train_idx = jnp.sort(perm[:n_test]), jnp.sort(perm[n_test:])

    def pairs(idx, k):
        j = idx[jax.random.permutation(k, idx.shape[0])]
        A = se3.inverse(H_cmd[idx]) @ H_cmd[j]
        B = C[idx] @ se3.inverse(C[j])
        A_true = se3.inverse(H_true[idx]) @ H_true[j]
        return A, B, A_true

    kp1, kp2 = jax.random.split(k_pair)
    A_tr, B_tr, At_tr = pairs(train_idx, kp1)
    A_te, B_te, At_te = pairs(test_idx, kp2)
    return ParallelDataset(
        H_cmd,
        H_true,
        C_true,
        C,
        X,
        T_base_target,
        train_idx,
        test_idx,
        A_tr,
        B_tr,
        At_tr,
        A_te,
        B_te,
        At_te,
        robot,
    )
