"""Collectors: pair recorded streams by host time and save them as jaxcal pose and point files.

Pose files (docs/io.md): CSV with header ``t,x,y,z,qw,qx,qy,qz`` (t in seconds, lengths in the
data's unit, quaternion w >= 0), or JSON ``{"unit": "mm", "poses": [4x4, ...], "t": [...]}``; point
files: CSV ``x,y,z``. A CSV file gets a sidecar ``<file>.meta.json`` stating its unit and origin,
since CSV has no place for it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence

import numpy as np

from ._quat import matrix_from_quaternion, pose_from_quaternion, quaternion_from_matrix
from ._recorder import read_recording
from ._robot_stream import euler_to_matrix

__all__ = [
    "device_clock",
    "poses_from_recording",
    "distances_from_recording",
    "interpolate_poses",
    "find_stations",
    "average_pose",
    "pair_poses",
    "pair_pose_distance",
    "save_poses",
    "save_points",
    "collect_hand_eye",
    "collect_laser",
]

Rows = Sequence[dict]


def _rows(sources: str | os.PathLike | Rows | Iterable) -> list[dict]:
    """Records from a recording path, a list of paths, or already-read rows."""
    if isinstance(sources, (str, os.PathLike)):
        return read_recording(sources)
    out: list[dict] = []
    for s in sources:
        if isinstance(s, dict):
            out.append(s)
        else:
            out += read_recording(s)
    return out


def device_clock(
    t_host: np.ndarray, ticks: np.ndarray, tick_s: float, *, window_s: float = 10.0
) -> np.ndarray:
    """Times on the host clock (s) from a device's own counter, free of host-side delivery jitter.

    ``t = ticks * tick_s + offset``, with ``offset`` the smallest ``t_host - ticks * tick_s`` within
    ``window_s`` of each sample: the least-delayed deliveries define the clock offset, and the
    window follows slow drift between the two clocks. A counter that goes backwards (device restart)
    starts a new segment. Samples must be in receive order.
    """
    t_host, ticks = np.asarray(t_host, float), np.asarray(ticks, float)
    out = np.empty_like(t_host)
    starts = [0, *(np.flatnonzero(np.diff(ticks) < 0) + 1).tolist(), len(t_host)]
    for a, b in zip(starts[:-1], starts[1:], strict=True):
        th, o = t_host[a:b], t_host[a:b] - ticks[a:b] * tick_s
        m = np.empty_like(o)
        dq: list[int] = []  # indices with increasing offsets: a sliding-window minimum
        lo = head = hi = 0
        for i in range(len(o)):
            while hi < len(o) and th[hi] <= th[i] + window_s:
                while len(dq) > head and o[dq[-1]] >= o[hi]:
                    dq.pop()
                dq.append(hi)
                hi += 1
            while th[lo] < th[i] - window_s:
                lo += 1
            while dq[head] < lo:
                head += 1
            m[i] = o[dq[head]]
        out[a:b] = ticks[a:b] * tick_s + m
    return out


def poses_from_recording(
    sources,
    device: str,
    *,
    handle: int | str | None = None,
    convention: str = "kuka",
    clock: str = "host",
    frame_rate_hz: float = 60.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Times (N,) in s and poses (N, 4, 4) in mm of one device, sorted by time.

    ``device="robot"``: ``T_base_flange`` from the pose lines (``convention`` for a, b, c).
    ``device="polaris"``: ``T_cam_tool`` of port ``handle`` (int or hex string; default the only
    handle that is ever ``ok``), only frames where it was tracked.
    ``clock="host"``: host receive times. ``clock="device"``: the device's own clock mapped onto the
    host clock (:func:`device_clock`): the robot's millisecond stamps, or the tracker's frame number
    at ``frame_rate_hz`` (set it to your camera's rate: 60 Hz for Polaris Spectra/Vega, 20 Hz
    Vicra).
    """
    if clock not in ("host", "device"):
        raise ValueError("clock must be 'host' or 'device'")
    rows = [r for r in _rows(sources) if r.get("device") == device]
    rows.sort(key=lambda r: r.get("n", 0))  # receive order, for the device clock
    if clock == "device":
        ticks = [r["data"]["time_ms"] if device == "robot" else r["frame"] for r in rows]
        tick_s = 1e-3 if device == "robot" else 1.0 / frame_rate_hz
        dev_t = device_clock(np.array([r["t"] for r in rows]), np.array(ticks, float), tick_s)
        rows = [dict(r, t=float(t)) for r, t in zip(rows, dev_t, strict=True)]
    ts, Ts = [], []
    if device == "robot":
        for r in rows:
            x, y, z, a, b, c = r["data"]["xyzabc"]
            T = np.eye(4)
            T[:3, :3] = euler_to_matrix(a, b, c, convention)
            T[:3, 3] = (x, y, z)
            ts.append(r["t"])
            Ts.append(T)
    elif device == "polaris":
        key = (
            None
            if handle is None
            else (f"{handle:02X}" if isinstance(handle, int) else handle.upper())
        )
        if key is None:
            seen = {h for r in rows for h, v in r["data"]["handles"].items() if v["status"] == "ok"}
            if len(seen) != 1:
                raise ValueError(
                    f"recording has tracked handles {sorted(seen)}: choose one with handle="
                )
            key = seen.pop()
        qs, ps = [], []
        for r in rows:
            h = r["data"]["handles"].get(key)
            if h is not None and h["status"] == "ok":
                ts.append(r["t"])
                qs.append(h["quaternion"])
                ps.append(h["translation"])
        Ts = list(pose_from_quaternion(np.array(qs).reshape(-1, 4), np.array(ps).reshape(-1, 3)))
    else:
        raise ValueError(f"no poses in device {device!r} records (robot or polaris)")
    t = np.asarray(ts, dtype=float)
    T = np.asarray(Ts, dtype=float).reshape(-1, 4, 4)
    order = np.argsort(t, kind="stable")
    return t[order], T[order]


def distances_from_recording(sources, device: str = "ild1700") -> tuple[np.ndarray, np.ndarray]:
    """Host times (N,) in s and laser distances (N,) in mm (readings with an error are skipped)."""
    rows = [
        r
        for r in _rows(sources)
        if r.get("device") == device and r["data"].get("distance_mm") is not None
    ]
    t = np.array([r["t"] for r in rows], dtype=float)
    d = np.array([r["data"]["distance_mm"] for r in rows], dtype=float)
    order = np.argsort(t, kind="stable")
    return t[order], d[order]


def _slerp(q0: np.ndarray, q1: np.ndarray, a: np.ndarray) -> np.ndarray:
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # shortest arc
    dot = np.abs(dot)
    th = np.arccos(np.clip(dot, -1.0, 1.0))
    s = np.sin(th)
    small = s < 1e-9
    w0 = np.where(small, 1 - a, np.sin((1 - a) * th) / np.where(small, 1, s))
    w1 = np.where(small, a, np.sin(a * th) / np.where(small, 1, s))
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def interpolate_poses(
    t: np.ndarray,
    T: np.ndarray,
    at: np.ndarray,
    *,
    method: str = "interpolate",
    max_gap_s: float = 0.05,
) -> tuple[np.ndarray, np.ndarray]:
    """Poses of a stream ``(t (N,), T (N,4,4))`` at times ``at`` (M,).

    ``method="interpolate"``: translation linear and rotation slerp between the two samples around
    each time, if they are at most ``max_gap_s`` apart. ``"nearest"``: the nearest sample, if it is
    within ``max_gap_s``. Returns (mask (M,) of times that got a pose, poses (K,4,4) for those).
    """
    t, T, at = np.asarray(t, float), np.asarray(T, float), np.asarray(at, float)
    if method not in ("interpolate", "nearest"):
        raise ValueError("method must be 'interpolate' or 'nearest'")
    if len(t) == 0:
        return np.zeros(len(at), bool), np.zeros((0, 4, 4))
    if method == "nearest":
        j = np.clip(np.searchsorted(t, at), 1, max(len(t) - 1, 1))
        left = np.maximum(j - 1, 0)
        pick = np.where(
            np.abs(at - t[left]) <= np.abs(t[np.minimum(j, len(t) - 1)] - at),
            left,
            np.minimum(j, len(t) - 1),
        )
        ok = np.abs(t[pick] - at) <= max_gap_s
        return ok, T[pick[ok]]
    j = np.searchsorted(t, at, side="right")  # t[j-1] <= at < t[j]
    i0, i1 = np.clip(j - 1, 0, len(t) - 1), np.clip(j, 0, len(t) - 1)
    ok = (j > 0) & (j < len(t)) & ((t[i1] - t[i0]) <= max_gap_s)
    ok |= (j > 0) & (t[i0] == at)  # exactly on a sample: no neighbour needed
    i0, i1 = i0[ok], i1[ok]
    span = t[i1] - t[i0]
    a = np.where(span > 0, (at[ok] - t[i0]) / np.where(span > 0, span, 1), 0.0)[:, None]
    q = _slerp(quaternion_from_matrix(T[i0, :3, :3]), quaternion_from_matrix(T[i1, :3, :3]), a)
    out = np.zeros((len(i0), 4, 4))
    out[:, :3, :3] = matrix_from_quaternion(q)
    out[:, :3, 3] = (1 - a) * T[i0, :3, 3] + a * T[i1, :3, 3]
    out[:, 3, 3] = 1.0
    return ok, out


def pair_poses(
    t_robot: np.ndarray,
    T_robot: np.ndarray,
    t_tracker: np.ndarray,
    T_tracker: np.ndarray,
    *,
    latency_s: float = 0.0,
    method: str = "interpolate",
    max_gap_s: float = 0.05,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pair each tracker pose with the robot pose at the same moment.

    A tracker sample received at host time ``t`` was measured at ``t - latency_s`` relative to the
    robot stream (``latency_s`` the tracker's extra delay; negative if the robot's is larger). The
    robot stream is resampled there (see :func:`interpolate_poses`). Returns (t (K,) the tracker
    times, T_base_flange (K,4,4), T_cam_tool (K,4,4)).
    """
    t_tracker = np.asarray(t_tracker, float)
    ok, T_r = interpolate_poses(
        t_robot, T_robot, t_tracker - latency_s, method=method, max_gap_s=max_gap_s
    )
    return t_tracker[ok], T_r, np.asarray(T_tracker, float)[ok]


def pair_pose_distance(
    t_robot: np.ndarray,
    T_robot: np.ndarray,
    t_laser: np.ndarray,
    d_laser: np.ndarray,
    *,
    latency_s: float = 0.0,
    method: str = "interpolate",
    max_gap_s: float = 0.05,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pair each laser distance with the robot pose when it was measured (``latency_s`` as in
    :func:`pair_poses`). Returns (t (K,), T_base_flange (K,4,4), distance_mm (K,))."""
    t_laser = np.asarray(t_laser, float)
    ok, T_r = interpolate_poses(
        t_robot, T_robot, t_laser - latency_s, method=method, max_gap_s=max_gap_s
    )
    return t_laser[ok], T_r, np.asarray(d_laser, float)[ok]


def average_pose(T: np.ndarray) -> np.ndarray:
    """Average of poses ``(N, 4, 4)`` as one ``(4, 4)`` pose (numpy, no JAX): translation the mean,
    rotation the chordal mean (the rotation nearest to the average matrix). For the iterated
    tangent-space mean with the covariance of that mean, use :func:`jaxcal.mean_pose`."""
    T = np.asarray(T, float).reshape(-1, 4, 4)
    U, _, Vt = np.linalg.svd(T[:, :3, :3].mean(axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    out = np.eye(4)
    out[:3, :3] = U @ D @ Vt
    out[:3, 3] = T[:, :3, 3].mean(axis=0)
    return out


def find_stations(
    t: np.ndarray,
    T: np.ndarray,
    *,
    max_speed_mm_s: float = 0.5,
    max_rate_deg_s: float = 0.05,
    min_duration_s: float = 0.2,
    settle_s: float = 0.05,
) -> list[tuple[float, float]]:
    """Intervals ``(t_start, t_end)`` where a pose stream stands still: consecutive samples moving
    slower than ``max_speed_mm_s`` and turning slower than ``max_rate_deg_s``, for at least
    ``min_duration_s`` after dropping ``settle_s`` at each end (vibration after a stop)."""
    t, T = np.asarray(t, float), np.asarray(T, float)
    if len(t) < 2:
        return []
    dt = np.maximum(np.diff(t), 1e-9)
    v = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1) / dt
    dR = np.einsum("nji,njk->nik", T[:-1, :3, :3], T[1:, :3, :3])
    ang = np.degrees(np.arccos(np.clip((np.trace(dR, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)))
    still = (v <= max_speed_mm_s) & (ang / dt <= max_rate_deg_s)  # between sample i and i+1
    out, i = [], 0
    while i < len(still):
        if not still[i]:
            i += 1
            continue
        j = i
        while j < len(still) and still[j]:
            j += 1
        a, b = t[i] + settle_s, t[j] - settle_s  # samples i..j stand still
        if b - a >= min_duration_s:
            out.append((float(a), float(b)))
        i = j
    return out


def _sidecar(path: str, meta: dict) -> None:
    with open(path + ".meta.json", "w") as f:
        json.dump(meta, f, indent=1)


def save_poses(
    path: str | os.PathLike,
    T: np.ndarray,
    t: np.ndarray | None = None,
    *,
    unit: str = "mm",
    source: str = "",
) -> None:
    """Write poses (N,4,4) as a jaxcal pose file: ``.json`` -> the JSON format, else CSV
    ``[t,]x,y,z,qw,qx,qy,qz`` (quaternion w >= 0) with a ``.meta.json`` sidecar naming the unit."""
    path = os.fspath(path)
    T = np.asarray(T, float).reshape(-1, 4, 4)
    if path.endswith(".json"):
        obj: dict = {"unit": unit, "poses": T.tolist()}
        if t is not None:
            obj["t"] = np.asarray(t, float).tolist()
        with open(path, "w") as f:
            json.dump(obj, f)
        return
    q = quaternion_from_matrix(T[:, :3, :3])
    cols = np.concatenate([T[:, :3, 3], q], axis=1)
    header = "x,y,z,qw,qx,qy,qz"
    if t is not None:
        cols = np.concatenate([np.asarray(t, float)[:, None], cols], axis=1)
        header = "t," + header
    np.savetxt(path, cols, delimiter=",", header=header, comments="", fmt="%.17g")
    _sidecar(
        path,
        {
            "unit": unit,
            "columns": header.split(","),
            "time": "s, host receive time (Unix epoch)" if t is not None else None,
            "source": source,
        },
    )


def save_points(
    path: str | os.PathLike, P: np.ndarray, *, unit: str = "mm", frame: str = "", source: str = ""
) -> None:
    """Write points (N,3) as CSV ``x,y,z`` with a ``.meta.json`` sidecar (unit, frame)."""
    path = os.fspath(path)
    np.savetxt(
        path,
        np.asarray(P, float).reshape(-1, 3),
        delimiter=",",
        header="x,y,z",
        comments="",
        fmt="%.17g",
    )
    _sidecar(path, {"unit": unit, "columns": ["x", "y", "z"], "frame": frame, "source": source})


def collect_hand_eye(
    sources,
    out_robot: str | os.PathLike,
    out_tracker: str | os.PathLike,
    *,
    handle: int | str | None = None,
    latency_s: float = 0.0,
    method: str = "interpolate",
    max_gap_s: float = 0.05,
    convention: str = "kuka",
    clock: str = "host",
    frame_rate_hz: float = 60.0,
    stations: bool = False,
    min_station_s: float = 0.2,
) -> int:
    """Pair robot and tracker poses from recordings and write two pose files with matching rows:
    ``out_robot`` (T_base_flange, i.e. T_base_gripper) and ``out_tracker`` (T_cam_tool, i.e.
    T_cam_target), ready for ``jaxcal calibrate hand-eye``. ``clock`` and ``frame_rate_hz`` as in
    :func:`poses_from_recording`.

    ``stations=False``: one row per tracker frame (robot pose interpolated, see :func:`pair_poses`).
    ``stations=True``: one row per place where the robot stood still for ``min_station_s``
    (:func:`find_stations`), both poses averaged over it (:func:`average_pose`), its time the middle
    of the stay; this is what a calibration wants, as timing errors no longer matter there.
    Returns the number of rows."""
    rows = _rows(sources)
    t_r, T_r = poses_from_recording(rows, "robot", convention=convention, clock=clock)
    t_c, T_c = poses_from_recording(
        rows, "polaris", handle=handle, clock=clock, frame_rate_hz=frame_rate_hz
    )
    if stations:
        t_c = t_c - latency_s
        ts, A_, B_ = [], [], []
        for a, b in find_stations(t_r, T_r, min_duration_s=min_station_s):
            cam = (t_c >= a) & (t_c <= b)
            if cam.any():
                rob = (t_r >= a) & (t_r <= b)
                ts.append((a + b) / 2)
                A_.append(average_pose(T_r[rob]))
                B_.append(average_pose(T_c[cam]))
        t, A, B = np.array(ts), np.array(A_).reshape(-1, 4, 4), np.array(B_).reshape(-1, 4, 4)
    else:
        t, A, B = pair_poses(
            t_r, T_r, t_c, T_c, latency_s=latency_s, method=method, max_gap_s=max_gap_s
        )
    save_poses(out_robot, A, t, source="robot pose stream, T_base_flange")
    save_poses(out_tracker, B, t, source="NDI tracker, T_cam_tool")
    return len(t)


def collect_laser(
    sources,
    out_poses: str | os.PathLike,
    out_points: str | os.PathLike,
    *,
    T_flange_laser: np.ndarray | None = None,
    offset_mm: float = 0.0,
    latency_s: float = 0.0,
    method: str = "interpolate",
    max_gap_s: float = 0.05,
    convention: str = "kuka",
    clock: str = "host",
) -> int:
    """Pair laser distances with robot poses and write the poses (T_base_flange per reading) and the
    measured points: in the laser frame ``(0, 0, offset_mm + d)`` (beam along +z, ``offset_mm`` from
    the laser origin to the start of its measuring range), or, given ``T_flange_laser``, in the
    robot base frame. ``clock`` applies to the robot stream (see :func:`poses_from_recording`; laser
    readings keep their host times, back-dated by the session when it knows the sample rate).
    Returns the number of pairs."""
    rows = _rows(sources)
    t_r, T_r = poses_from_recording(rows, "robot", convention=convention, clock=clock)
    t_l, d = distances_from_recording(rows)
    t, T, d = pair_pose_distance(
        t_r, T_r, t_l, d, latency_s=latency_s, method=method, max_gap_s=max_gap_s
    )
    P = np.zeros((len(d), 4))
    P[:, 2] = offset_mm + d
    P[:, 3] = 1.0
    frame = "laser"
    if T_flange_laser is not None:
        P = np.einsum("nij,nj->ni", T @ np.asarray(T_flange_laser, float), P)
        frame = "robot base"
    save_poses(out_poses, T, t, source="robot pose stream, T_base_flange at each laser reading")
    save_points(out_points, P[:, :3], frame=frame, source="ILD1700 laser distances")
    return len(t)
