"""Nominal kinematic tables of common robots (published values; metres and radians)."""

from __future__ import annotations

import numpy as np

from ._model import KinematicModel, from_dh

_PI = np.pi
_UR_ALPHA = [_PI / 2, 0.0, 0.0, _PI / 2, -_PI / 2, 0.0]
_UR_LIMIT = np.full(6, 2 * _PI)  # e-Series: +-360 deg on every joint


def _ur(d1, a2, a3, d4, d5, d6, name):
    return dict(
        a=[0.0, a2, a3, 0.0, 0.0, 0.0],
        alpha=_UR_ALPHA,
        d=[d1, 0.0, 0.0, d4, d5, d6],
        theta_offset=np.zeros(6),
        convention="standard",
        lower=-_UR_LIMIT,
        upper=_UR_LIMIT,
        name=name,
    )


def _iiwa(d1, d3, d5, d7, name):
    lim = np.deg2rad([170, 120, 170, 120, 170, 120, 175])
    return dict(
        a=np.zeros(7),
        alpha=[-_PI / 2, _PI / 2, _PI / 2, -_PI / 2, -_PI / 2, _PI / 2, 0.0],
        d=[d1, 0.0, d3, 0.0, d5, 0.0, d7],
        theta_offset=np.zeros(7),
        convention="standard",
        lower=-lim,
        upper=lim,
        name=name,
    )


_TABLES = {
    # Corke, Robotics Toolbox for MATLAB, mdl_puma560 (standard DH; Corke & Armstrong-Helouvry
    # 1994).
    "puma560": dict(
        a=[0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0],
        alpha=[_PI / 2, 0.0, -_PI / 2, _PI / 2, -_PI / 2, 0.0],
        d=[0.0, 0.0, 0.15005, 0.4318, 0.0, 0.0],
        theta_offset=np.zeros(6),
        convention="standard",
        lower=np.deg2rad([-160, -45, -225, -110, -100, -266]),
        upper=np.deg2rad([160, 225, 45, 170, 100, 266]),
        name="puma560",
    ),
    # Universal Robots, "DH parameters for calculations of kinematics and dynamics" (UR e-Series).
    "ur5e": _ur(0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996, "ur5e"),
    "ur10e": _ur(0.1807, -0.6127, -0.57155, 0.17415, 0.11985, 0.11655, "ur10e"),
    # KUKA LBR iiwa 7 R800 / 14 R820 specifications (link offsets 340/400/400/126 and
    # 360/420/400/126 mm, axis limits), in the usual standard-DH frame assignment.
    "iiwa7": _iiwa(0.340, 0.400, 0.400, 0.126, "iiwa7"),
    "iiwa14": _iiwa(0.360, 0.420, 0.400, 0.126, "iiwa14"),
    # Franka Emika, "Robot and interface specifications" (modified DH, Craig) incl. flange d =
    # 0.107.
    "panda": dict(
        a=[0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088],
        alpha=[0.0, -_PI / 2, _PI / 2, _PI / 2, -_PI / 2, _PI / 2, _PI / 2],
        d=[0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0],
        theta_offset=np.zeros(7),
        convention="modified",
        lower=[-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973],
        upper=[2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
        name="panda",
        flange=np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.107], [0, 0, 0, 1]]),
    ),
}

ROBOTS = tuple(_TABLES)
_UNITS = {"m": 1.0, "mm": 1000.0}


def robot(name: str, unit: str = "m", hayati: bool = False) -> KinematicModel:
    """Nominal model of a preset robot: ``"puma560"``, ``"ur5e"``, ``"ur10e"``, ``"iiwa7"``,
    ``"iiwa14"`` or ``"panda"``, with lengths in ``unit`` (``"m"`` or ``"mm"``) and joint limits.

    ``hayati=True`` puts Hayati's ``beta`` on the links joining (nearly) parallel axes (UR joints
    2-3, Puma joint 2), the parameterisation that stays continuous when those axes are misaligned.
    """
    key = str(name).lower()
    if key not in _TABLES:
        raise ValueError(f"robot: unknown robot {name!r}; choose one of {', '.join(ROBOTS)}")
    if unit not in _UNITS:
        raise ValueError(f"robot: unit must be 'm' or 'mm', got {unit!r}")
    m = from_dh(**_TABLES[key])
    if hayati:
        from ._model import with_hayati

        m = with_hayati(m)
    return m.scaled(_UNITS[unit], unit) if unit != "m" else m
