"""Joint kinematic and hand-eye calibration: the robot's parameters with ``X`` and ``Y`` of
``A X = Y B``, where ``A`` comes from the (calibrated) kinematic model rather than the
controller."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _checks
from ..lie import _se3 as se3
from ..solve._result import Result, Statistics
from ._calibrate import KinematicCalibration, calibrate_kinematics
from ._model import KinematicModel

SETUPS = ("eye_in_hand", "eye_to_hand")


class KinematicHandEye(Result):
    """Result of :func:`kinematic_hand_eye`.

    Attributes:
        X, Y: ``(4, 4)``. Eye-in-hand: ``X = T_flange_cam``, ``Y = T_base_target``; eye-to-hand:
            ``X = T_base_cam``, ``Y = T_flange_target``.
        model: the calibrated kinematic model.
        covariance, std: joint, over :attr:`names` = ``X.rx..X.tz, Y.rx..Y.tz`` then the link
            parameters (right perturbations of ``X`` and ``Y``; rad and length).
        fixed: ``{name: reason}`` of link parameters not identified (the flange frame's are absorbed
            by ``X`` or ``Y``, the first joint's by the other).
        calibration: the underlying :class:`KinematicCalibration` (pose data
            ``T_target_cam = Y^-1 F(q) X`` eye-in-hand, ``T_cam_target = X^-1 F(q) Y`` eye-to-hand).
        rank, condition, noise_variance, num_steps, status_code, unit: of that calibration's solve.
    """

    X: Float[Array, "4 4"]
    Y: Float[Array, "4 4"]
    model: KinematicModel
    calibration: KinematicCalibration
    setup: str = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)

    @property
    def fixed(self) -> dict[str, str]:
        """``{name: reason}`` of the link parameters held at nominal."""
        return self.calibration.fixed

    def predict(self, q: Float[Array, "... n"]) -> Float[Array, "... 4 4"]:
        """Predicted ``T_cam_target`` at configurations ``q``."""
        F = self.model.forward(q)
        if self.setup == "eye_in_hand":
            return se3.inverse(self.X) @ se3.inverse(F) @ self.Y
        return se3.inverse(self.X) @ F @ self.Y

    def title(self) -> str:
        return f"joint kinematic + hand-eye ({self.setup})"

    def _summary_lines(self) -> list[str]:
        """The calibration's table with ``X``/``Y`` names (angles in degrees)."""
        inv = "Y" if self.setup == "eye_in_hand" else "X"
        other = "X" if inv == "Y" else "Y"
        head = f"{self.title()}: {other} = tool frame; {inv} = inverse of the table's base frame"
        return [head] + [
            line.replace("base.", f"inv({inv}).").replace("tool.", f"{other}.")
            for line in self.calibration._summary_lines()
        ]


def kinematic_hand_eye(
    model: KinematicModel,
    q: Float[Array, "N n"],
    T_cam_target: Float[Array, "N 4 4"],
    setup: str = "eye_in_hand",
    *,
    X=None,
    Y=None,
    sigma=None,
    fixed=None,
    **kwargs,
) -> KinematicHandEye:
    """Calibrate the robot's kinematics jointly with hand-eye ``X`` and ``Y``.

    Eye-in-hand (camera on the flange, target fixed): ``T_cam_target_i = X^-1 F(q_i)^-1 Y`` with
    ``X = T_flange_cam`` and ``Y = T_base_target``. Eye-to-hand (camera fixed, target on the
    flange): ``T_cam_target_i = X^-1 F(q_i) Y`` with ``X = T_base_cam``, ``Y = T_flange_target``.
    ``F`` is the model's ``T_base_flange``, so unlike :func:`jaxcal.hand_eye` the flange poses are
    not taken as truth. ``X``/``Y``: optional initial guesses; ``sigma``: camera noise
    ``(rotation_rad, length)``; other keywords go to :func:`calibrate_kinematics`.
    """
    if setup not in SETUPS:
        raise ValueError(f"kinematic_hand_eye: setup must be one of {SETUPS}, got {setup!r}")
    eager = not _checks.is_traced(T_cam_target)
    if eager:
        _checks.check_poses("T_cam_target", T_cam_target, min_count=3)
        T_cam_target = _checks.nearest_rigid(np.asarray(T_cam_target, dtype=np.float64))
    C = jnp.asarray(T_cam_target)
    if setup == "eye_in_hand":
        meas = C  # T_cam_target = inv(T_target_cam), T_target_cam = Y^-1 F X
        base = None if Y is None else se3.inverse(jnp.asarray(Y))
        tool = None if X is None else jnp.asarray(X)
    else:
        meas = C  # T_cam_target = X^-1 F Y
        base = None if X is None else se3.inverse(jnp.asarray(X))
        tool = None if Y is None else jnp.asarray(Y)
    r = calibrate_kinematics(
        model,
        q,
        meas,
        "pose",
        base=base,
        tool=tool,
        sigma=sigma,
        fixed=fixed,
        _inverse=setup == "eye_in_hand",
        **kwargs,
    )
    B = r.base
    inverted = se3.inverse(B)
    if setup == "eye_in_hand":
        Xh, Yh = r.tool, inverted
    else:
        Xh, Yh = inverted, r.tool
    # Re-express the base block for its inverse (right perturbations): inv(B exp(d)) = inv(B)
    # exp(-Ad_B d).
    names = list(r.names)
    p = len(names)
    M = jnp.eye(p, dtype=r.covariance.dtype)
    ib = names.index("base.rx")
    M = M.at[ib : ib + 6, ib : ib + 6].set(-se3.adjoint(B))
    cov = M @ jnp.where(jnp.isfinite(r.covariance), r.covariance, 0.0) @ M.T
    cov = jnp.where(jnp.isfinite(r.covariance), cov, r.covariance)
    inv_name, tool_name = ("Y", "X") if setup == "eye_in_hand" else ("X", "Y")
    renamed = [
        nm.replace("base.", f"{inv_name}.").replace("tool.", f"{tool_name}.") for nm in names
    ]
    order = [renamed.index(f"X.{s}") for s in ("rx", "ry", "rz", "tx", "ty", "tz")]
    order += [renamed.index(f"Y.{s}") for s in ("rx", "ry", "rz", "tx", "ty", "tz")]
    order += [i for i, nm in enumerate(renamed) if not nm.startswith(("X.", "Y."))]
    idx = jnp.array(order)
    cov = cov[idx][:, idx]
    stats = Statistics.of(r, covariance=cov, std=jnp.sqrt(jnp.diag(cov)))
    return KinematicHandEye(
        X=Xh,
        Y=Yh,
        model=r.model,
        calibration=r,
        **stats._asdict(),
        unit=r.unit,
        setup=setup,
        names=tuple(renamed[i] for i in order),
    )
