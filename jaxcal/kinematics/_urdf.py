"""A URDF reader for serial chains (standard library XML parser), giving a POE model."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

import jax.numpy as jnp
import numpy as np

from ._model import KinematicModel

_MOVING = {"revolute": "R", "continuous": "R", "prismatic": "P"}


def _floats(text: str | None, n: int, default, what: str) -> np.ndarray:
    if text is None:
        return np.asarray(default, dtype=np.float64)
    try:
        v = np.array([float(s) for s in text.split()])
    except ValueError:
        raise ValueError(f"from_urdf: {what} must be {n} numbers, got {text!r}") from None
    if v.size != n or not np.all(np.isfinite(v)):
        raise ValueError(f"from_urdf: {what} must be {n} finite numbers, got {text!r}")
    return v


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    # URDF's fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll).
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def from_urdf(
    path, base_link: str | None = None, tip_link: str | None = None, unit: str = "m"
) -> KinematicModel:
    """The chain from ``base_link`` to ``tip_link`` of a URDF file (or XML string) as a POE model.

    Revolute, continuous and prismatic joints move; fixed joints fold into the chain. Each joint's
    ``<origin xyz rpy>`` and ``<axis xyz>`` give its screw in the base frame at ``q = 0``;
    ``<limit lower upper>`` gives the joint limits (none for continuous joints). The model's flange
    is ``tip_link``. By default the base is the root link and the tip the chain's only leaf. URDF
    lengths are metres; ``unit="mm"`` scales them.
    """
    text = str(path)
    if text.lstrip().startswith("<"):
        root = ET.fromstring(text)
        where = "URDF string"
    else:
        if not os.path.exists(text):
            raise FileNotFoundError(f"from_urdf: no such file {text!r}")
        root = ET.parse(text).getroot()
        where = text
    if root.tag != "robot":
        raise ValueError(f"from_urdf: {where}: root element is <{root.tag}>, not <robot>")
    joints = {}
    for j in root.findall("joint"):
        child, parent = j.find("child"), j.find("parent")
        if child is None or parent is None:
            raise ValueError(f"from_urdf: joint {j.get('name')!r} lacks <parent> or <child>")
        joints[child.get("link")] = j
    links = {lk.get("name") for lk in root.findall("link")} | set(joints)
    parents = {j.find("parent").get("link") for j in joints.values()}
    if base_link is None:
        roots = sorted(links - set(joints))
        if len(roots) != 1:
            raise ValueError(
                f"from_urdf: {where}: cannot tell the base link among {roots}; pass base_link"
            )
        base_link = roots[0]
    if tip_link is None:
        leaves = sorted(set(joints) - parents)
        if len(leaves) != 1:
            raise ValueError(f"from_urdf: {where}: several leaf links {leaves}; pass tip_link")
        tip_link = leaves[0]
    for nm, lk in (("base_link", base_link), ("tip_link", tip_link)):
        if lk not in links:
            raise ValueError(f"from_urdf: {nm} {lk!r} is not a link of {where}")
    chain = []
    link = tip_link
    while link != base_link:
        if link not in joints:
            raise ValueError(f"from_urdf: {tip_link!r} is not below {base_link!r} in {where}")
        chain.append(joints[link])
        link = joints[link].find("parent").get("link")
    chain.reverse()

    T = np.eye(4)
    screws, types, lower, upper = [], [], [], []
    for j in chain:
        jname = j.get("name")
        origin = j.find("origin")
        xyz = _floats(
            None if origin is None else origin.get("xyz"),
            3,
            np.zeros(3),
            f"joint {jname!r} origin xyz",
        )
        rpy = _floats(
            None if origin is None else origin.get("rpy"),
            3,
            np.zeros(3),
            f"joint {jname!r} origin rpy",
        )
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = _rpy(*rpy), xyz
        T = T @ step
        kind = j.get("type")
        if kind == "fixed":
            continue
        if kind not in _MOVING:
            raise ValueError(
                f"from_urdf: joint {jname!r} has type {kind!r}; only revolute, continuous, "
                "prismatic and fixed joints are supported"
            )
        ax = j.find("axis")
        axis = _floats(
            None if ax is None else ax.get("xyz"), 3, [1.0, 0.0, 0.0], f"joint {jname!r} axis"
        )
        if np.linalg.norm(axis) < 1e-12:
            raise ValueError(f"from_urdf: joint {jname!r} has a zero axis")
        w = T[:3, :3] @ (axis / np.linalg.norm(axis))
        p = T[:3, 3]
        types.append(_MOVING[kind])
        screws.append(
            np.concatenate([w, -np.cross(w, p)])
            if kind != "prismatic"
            else np.concatenate([np.zeros(3), w])
        )
        lim = j.find("limit")
        lo = (
            -np.inf
            if (lim is None or kind == "continuous" or lim.get("lower") is None)
            else float(lim.get("lower"))
        )
        hi = (
            np.inf
            if (lim is None or kind == "continuous" or lim.get("upper") is None)
            else float(lim.get("upper"))
        )
        lower.append(lo)
        upper.append(hi)
    if not screws:
        raise ValueError(f"from_urdf: no moving joint between {base_link!r} and {tip_link!r}")
    name = root.get("name", "")
    m = KinematicModel(
        jnp.asarray(np.stack(screws)),
        jnp.eye(4),
        jnp.asarray(T),
        jnp.asarray(lower),
        jnp.asarray(upper),
        "poe",
        tuple(types),
        (),
        name,
        "m",
    )
    if unit == "m":
        return m
    if unit != "mm":
        raise ValueError(f"from_urdf: unit must be 'm' or 'mm', got {unit!r}")
    return m.scaled(1000.0, "mm")
