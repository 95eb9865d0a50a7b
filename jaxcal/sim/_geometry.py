"""Simulators with ground truth for the geometric calibrations: noisy points on lines, planes,
spheres, cylinders (partial arcs) and cube corners; a tracked-probe groove plate (Polaris-like
noise); pivoting probes; and a flange-mounted single-point laser (ILD1700-like noise and range).

Lengths in mm by convention of the defaults (every function takes the caller's unit). Randomness
only through explicit ``jax.random`` keys; all functions return jax arrays (laser scans drop
readings that are out of range, so they run eagerly).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ..lie import _se3 as se3, _so3 as so3

__all__ = [
    "line_points",
    "plane_points",
    "sphere_points",
    "cylinder_points",
    "cube_corner_points",
    "GrooveScene",
    "groove_plate",
    "ProbeSession",
    "groove_probe_session",
    "pivot_poses",
    "LaserScan",
    "laser_poses",
    "laser_scan",
    "POLARIS_NOISE_RMS",
    "ILD1700_RANGE",
    "ILD1700_NOISE",
]

POLARIS_NOISE_RMS = 0.25  # mm, 3-D RMS of a tracked point (NDI Polaris-like)
ILD1700_RANGE = (
    45.0,
    95.0,
)  # mm, measuring range of an optoNCDT ILD1700-50 (start 45 mm, span 50 mm)
ILD1700_NOISE = 0.01  # mm, 1-sigma distance noise used by default


def _unit(v):
    v = jnp.asarray(v, jnp.float64)
    return v / jnp.linalg.norm(v)


def _basis(u):
    a = jnp.abs(u)
    ref = jnp.eye(3)[jnp.argmin(a)]
    e1 = _unit(jnp.cross(u, ref))
    return e1, jnp.cross(u, e1)


@partial(jax.jit, static_argnames=("n",))
def line_points(key, point, direction, n: int = 30, length: float = 40.0, noise: float = 0.0):
    """``n`` points evenly along ``[-length/2, length/2]`` of the line, ordered along ``direction``,
    with isotropic Gaussian noise ``noise`` per coordinate. Returns ``(n, 3)``."""
    s = jnp.linspace(-length / 2, length / 2, n)
    P = jnp.asarray(point, jnp.float64) + s[:, None] * _unit(direction)
    return P + noise * jax.random.normal(key, P.shape)


@partial(jax.jit, static_argnames=("n",))
def plane_points(key, point, normal, n: int = 50, size: float = 40.0, noise: float = 0.0):
    """``n`` points uniform in a ``size x size`` square of the plane centred at ``point``."""
    k1, k2 = jax.random.split(key)
    e1, e2 = _basis(_unit(normal))
    uv = jax.random.uniform(k1, (n, 2), minval=-size / 2, maxval=size / 2)
    P = jnp.asarray(point, jnp.float64) + uv[:, :1] * e1 + uv[:, 1:] * e2
    return P + noise * jax.random.normal(k2, P.shape)


@partial(jax.jit, static_argnames=("n",))
def sphere_points(
    key,
    center,
    radius,
    n: int = 50,
    cap_angle: float = np.pi,
    axis=(0.0, 0.0, 1.0),
    noise: float = 0.0,
):
    """``n`` points uniform on the spherical cap of half-angle ``cap_angle`` (pi: whole sphere)
    about ``axis``; noise per coordinate."""
    k1, k2, k3 = jax.random.split(key, 3)
    z = jax.random.uniform(k1, (n,), minval=jnp.cos(cap_angle), maxval=1.0)
    phi = jax.random.uniform(k2, (n,), minval=0.0, maxval=2 * jnp.pi)
    r = jnp.sqrt(1 - z * z)
    a = _unit(axis)
    e1, e2 = _basis(a)
    d = z[:, None] * a + (r * jnp.cos(phi))[:, None] * e1 + (r * jnp.sin(phi))[:, None] * e2
    P = jnp.asarray(center, jnp.float64) + radius * d
    return P + noise * jax.random.normal(k3, P.shape)


@partial(jax.jit, static_argnames=("n",))
def cylinder_points(
    key,
    point,
    axis,
    radius,
    n: int = 200,
    arc: float = 2 * np.pi,
    length: float = 40.0,
    noise: float = 0.0,
    arc_center: float = 0.0,
):
    """``n`` points uniform on a cylinder patch: angles in ``arc_center +- arc/2`` (rad, measured in
    the axis' perpendicular basis), axial positions in ``+- length/2`` about ``point``; noise per
    coordinate. Returns ``(n, 3)``."""
    k1, k2, k3 = jax.random.split(key, 3)
    u = _unit(axis)
    e1, e2 = _basis(u)
    ang = arc_center + jax.random.uniform(k1, (n,), minval=-arc / 2, maxval=arc / 2)
    z = jax.random.uniform(k2, (n,), minval=-length / 2, maxval=length / 2)
    P = (
        jnp.asarray(point, jnp.float64)
        + z[:, None] * u
        + radius * (jnp.cos(ang)[:, None] * e1 + jnp.sin(ang)[:, None] * e2)
    )
    return P + noise * jax.random.normal(k3, P.shape)


@partial(jax.jit, static_argnames=("n_per_face",))
def cube_corner_points(
    key,
    T_base_corner,
    n_per_face: int = 40,
    size: float = 40.0,
    margin: float = 3.0,
    noise: float = 0.0,
):
    """Points on the three faces ``x=0, y=0, z=0`` of a cube corner frame (the cube in the positive
    octant), ``margin`` away from the edges. Returns ``(points_a, points_b, points_c)``."""
    out = []
    for k, kk in enumerate(jax.random.split(key, 3)):
        k1, k2 = jax.random.split(kk)
        uv = jax.random.uniform(k1, (n_per_face, 2), minval=margin, maxval=size)
        idx = [j for j in range(3) if j != k]
        q = jnp.zeros((n_per_face, 3)).at[:, idx[0]].set(uv[:, 0]).at[:, idx[1]].set(uv[:, 1])
        P = se3.apply(jnp.asarray(T_base_corner, jnp.float64), q)
        out.append(P + noise * jax.random.normal(k2, P.shape))
    return tuple(out)


def _tracker_noise(key, shape, noise_rms, anisotropy, R_cam=None):
    """Gaussian noise with 3-D RMS ``noise_rms`` and relative per-axis std ``anisotropy`` (camera
    axes; Polaris is worse along its viewing axis z)."""
    a = jnp.asarray(anisotropy, jnp.float64)
    a = a / jnp.sqrt(jnp.sum(a * a))
    return noise_rms * a * jax.random.normal(key, shape)


class GrooveScene(NamedTuple):
    """Probe-tip points along a tool's X and Y grooves (camera frame) and the touched origin."""

    points_x: Array
    points_y: Array
    origin: Array
    T_cam_tool: Array


@partial(jax.jit, static_argnames=("n_per_groove",))
def groove_plate(
    key,
    T_cam_tool,
    n_per_groove: int = 30,
    length: float = 40.0,
    start: float = 5.0,
    noise_rms: float = POLARIS_NOISE_RMS,
    anisotropy=(1.0, 1.0, 1.0),
) -> GrooveScene:
    """A groove plate: points at ``start .. start+length`` along the tool's x and y axes (ordered
    outward) and the origin, mapped to the camera and perturbed by tracker noise (3-D RMS
    ``noise_rms``, relative per-camera-axis std ``anisotropy``, e.g. ``(1, 1, 3)``)."""
    k1, k2, k3 = jax.random.split(key, 3)
    s = jnp.linspace(start, start + length, n_per_groove)
    z = jnp.zeros_like(s)
    T = jnp.asarray(T_cam_tool, jnp.float64)
    px = se3.apply(T, jnp.stack([s, z, z], -1))
    py = se3.apply(T, jnp.stack([z, s, z], -1))
    o = T[:3, 3]

    def nz(k, shp):
        return _tracker_noise(k, shp, noise_rms, anisotropy)

    return GrooveScene(px + nz(k1, px.shape), py + nz(k2, py.shape), o + nz(k3, (3,)), T)


class ProbeSession(NamedTuple):
    """Tracker poses of a probe tracing a tool's grooves, plus the (static) tool marker's poses."""

    T_cam_probe_x: Array
    T_cam_probe_y: Array
    T_cam_probe_origin: Array
    T_cam_marker: Array
    T_marker_tool: Array
    tip: Array


def _noisy_pose(key, T, rot_noise, trans_noise_rms, anisotropy):
    k1, k2 = jax.random.split(key)
    shape = T.shape[:-2]
    dR = so3.exp_matrix(rot_noise * jax.random.normal(k1, (*shape, 3)))
    dt = _tracker_noise(k2, (*shape, 3), trans_noise_rms, anisotropy)
    R = T[..., :3, :3] @ dR
    return se3.from_rt(R, T[..., :3, 3] + dt)


@partial(jax.jit, static_argnames=("n_per_groove", "n_origin", "n_marker"))
def groove_probe_session(
    key,
    T_cam_marker,
    T_marker_tool,
    tip,
    n_per_groove: int = 30,
    length: float = 40.0,
    start: float = 5.0,
    n_origin: int = 1,
    n_marker: int = 10,
    trans_noise_rms: float = POLARIS_NOISE_RMS,
    rot_noise: float = 0.0,
    anisotropy=(1.0, 1.0, 1.0),
    max_tilt: float = 0.5,
) -> ProbeSession:
    """Simulated tracker data for :func:`jaxcal.tool_frame_from_probe`: the probe (tip offset
    ``tip`` in its frame) is held at random tilts up to ``max_tilt`` rad with its tip on the
    grooves, and each probe and marker pose gets tracker noise (translation 3-D RMS
    ``trans_noise_rms`` with per-axis ``anisotropy`` in the camera frame, rotation ``rot_noise`` rad
    per axis)."""
    ks = jax.random.split(key, 8)
    M = jnp.asarray(T_cam_marker, jnp.float64)
    T_cam_tool = M @ jnp.asarray(T_marker_tool, jnp.float64)
    tip = jnp.asarray(tip, jnp.float64)
    s = jnp.linspace(start, start + length, n_per_groove)
    z = jnp.zeros_like(s)

    def probes(k, q_tool):
        n = q_tool.shape[0]
        k1, k2 = jax.random.split(k)
        R = T_cam_tool[:3, :3] @ so3.exp_matrix(
            max_tilt * jax.random.uniform(k1, (n, 3), minval=-1, maxval=1)
        )
        p = se3.apply(T_cam_tool, q_tool)
        T = se3.from_rt(R, p - R @ tip)
        return _noisy_pose(k2, T, rot_noise, trans_noise_rms, anisotropy)

    Tx = probes(ks[0], jnp.stack([s, z, z], -1))
    Ty = probes(ks[1], jnp.stack([z, s, z], -1))
    To = probes(ks[2], jnp.zeros((n_origin, 3)))
    Ms = _noisy_pose(
        ks[3], jnp.broadcast_to(M, (n_marker, 4, 4)), rot_noise, trans_noise_rms, anisotropy
    )
    return ProbeSession(Tx, Ty, To, Ms, jnp.asarray(T_marker_tool, jnp.float64), tip)


@partial(jax.jit, static_argnames=("n",))
def pivot_poses(
    key,
    tip,
    pivot,
    n: int = 40,
    max_angle: float = 0.6,
    rot_noise: float = 0.0,
    trans_noise_rms: float = 0.0,
    anisotropy=(1.0, 1.0, 1.0),
):
    """``n`` tracker poses ``T_cam_marker`` of a tool pivoting with its tip (``tip`` in the marker
    frame) on ``pivot`` (camera frame), tilted about random axes up to ``max_angle``; with noise."""
    k1, k2 = jax.random.split(key)
    R = so3.exp_matrix(max_angle * jax.random.uniform(k1, (n, 3), minval=-1, maxval=1))
    tip, pivot = jnp.asarray(tip, jnp.float64), jnp.asarray(pivot, jnp.float64)
    T = se3.from_rt(R, pivot - jnp.einsum("nij,j->ni", R, tip))
    return _noisy_pose(k2, T, rot_noise, trans_noise_rms, anisotropy)


class LaserScan(NamedTuple):
    """Flange poses and laser readings that hit the target within range, and the true hit points."""

    T_base_flange: Array
    distances: Array
    points: Array
    num_dropped: int


@jax.jit
def laser_poses(key, aim_points, origin, direction, standoff=(55.0, 85.0), max_tilt: float = 0.4):
    """Flange poses that point the beam (``origin``, ``direction`` in the flange frame) at each of
    ``aim_points`` (``(n, 3)``, base frame) from a stand-off uniform in ``standoff``, the beam
    tilted from the base's -z axis by up to ``max_tilt`` rad about random horizontal axes, with
    random roll about the beam."""
    aim = jnp.asarray(aim_points, jnp.float64)
    n = aim.shape[0]
    k1, k2, k3 = jax.random.split(key, 3)
    u = _unit(direction)
    o = jnp.asarray(origin, jnp.float64)
    # Rotation taking the flange's beam direction to the base's -z, then tilt and roll.
    e1, e2 = _basis(u)
    F = jnp.stack([e1, e2, u], -1)  # flange frame -> "beam frame" columns
    B = jnp.diag(jnp.array([1.0, -1.0, -1.0]))  # beam frame -> base: beam along -z
    tilt = so3.exp_matrix(
        jnp.concatenate(
            [
                max_tilt * jax.random.uniform(k1, (n, 2), minval=-1, maxval=1) / np.sqrt(2),
                jnp.zeros((n, 1)),
            ],
            -1,
        )
    )
    roll = so3.exp_matrix(
        jnp.concatenate(
            [jnp.zeros((n, 2)), jax.random.uniform(k2, (n, 1), minval=-np.pi, maxval=np.pi)], -1
        )
    )
    R = tilt @ B[None] @ roll @ F.T[None]
    d = jax.random.uniform(k3, (n,), minval=standoff[0], maxval=standoff[1])
    beam = jnp.einsum("nij,j->ni", R, u)
    t = aim - d[:, None] * beam - jnp.einsum("nij,j->ni", R, o)
    return se3.from_rt(R, t)


def _ray_hit(p, v, target):
    kind = target[0]
    if kind == "plane":
        n, h = jnp.asarray(target[1], jnp.float64), target[2]
        den = v @ n
        return (h - p @ n) / den
    if kind == "sphere":
        c, rho = jnp.asarray(target[1], jnp.float64), target[2]
        w = p - c
        b = jnp.sum(w * v, -1)
        disc = b * b - (jnp.sum(w * w, -1) - rho**2)
        return jnp.where(disc >= 0, -b - jnp.sqrt(jnp.maximum(disc, 0)), jnp.inf)
    if kind == "cylinder":
        c, a, R = jnp.asarray(target[1], jnp.float64), _unit(target[2]), target[3]
        w = p - c
        wp = w - (w @ a)[:, None] * a
        vp = v - (v @ a)[:, None] * a
        A = jnp.sum(vp * vp, -1)
        b = jnp.sum(wp * vp, -1)
        disc = b * b - A * (jnp.sum(wp * wp, -1) - R**2)
        return jnp.where(disc >= 0, (-b - jnp.sqrt(jnp.maximum(disc, 0))) / A, jnp.inf)
    raise ValueError(f"unknown target kind {kind!r}")


def laser_scan(
    key,
    T_base_flange,
    origin,
    direction,
    target,
    noise: float = ILD1700_NOISE,
    measuring_range=ILD1700_RANGE,
    drop_out_of_range: bool = True,
) -> LaserScan:
    """Laser readings for flange poses: ray ``T @ (origin + d direction)`` intersected with
    ``target`` (``("plane", n, h)``, ``("sphere", c, rho)`` or ``("cylinder", point, axis, R)``,
    base frame), plus Gaussian noise ``noise``; readings outside ``measuring_range`` (or misses) are
    dropped, as the ILD1700 reports them as errors without a distance."""
    T = jnp.asarray(T_base_flange, jnp.float64)
    u = _unit(direction)
    o = jnp.asarray(origin, jnp.float64)
    p = se3.apply(T, o)
    v = jnp.einsum("nij,j->ni", T[:, :3, :3], u)
    d = _ray_hit(p, v, target)
    pts = p + d[:, None] * v
    dn = d + noise * jax.random.normal(key, d.shape)
    ok = np.asarray(jnp.isfinite(d) & (dn >= measuring_range[0]) & (dn <= measuring_range[1]))
    if not drop_out_of_range:
        return LaserScan(T, dn, pts, 0)
    return LaserScan(T[ok], dn[ok], pts[ok], int((~ok).sum()))
