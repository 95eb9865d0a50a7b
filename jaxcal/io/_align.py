"""Unsynchronised pose streams: interpolation (slerp), time-offset estimation, pose selection.

Time offset convention: ``offset`` is added to stream ``a``'s clock to put it on stream ``b``'s
clock, so the event ``a`` stamps at ``t`` is stamped ``t + offset`` by ``b``.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from ..lie import _so3 as so3
from ._posefile import PoseSeries

# One compiled function per operation: eager JAX would dispatch (and compile) op by op per shape.
_quat_of = jax.jit(so3.from_matrix)
_matrix_of = jax.jit(so3.to_matrix)


@jax.jit
def _slerp(q0, q1, frac):
    # q0 (q0^-1 q1)^frac along the short arc (docs/io.md, 'Unsynchronised streams')
    return so3.mul(q0, so3.exp(frac[:, None] * so3.log(so3.mul(so3.conjugate(q0), q1))))


@jax.jit
def _step_angles(q):
    return so3.angle(so3.mul(so3.conjugate(q[:-1]), q[1:]))


@dataclasses.dataclass(frozen=True)
class AlignedPoses:
    """Pairs of poses of two streams at common instants.

    Attributes:
        T_a, T_b: ``(M, 4, 4)`` poses of each stream at the same instants (``a`` interpolated).
        t: ``(M,)`` the instants on ``b``'s clock (s).
        offset: the time offset used (s, see module docstring); ``estimated``: whether it was
        estimated.
    """

    T_a: np.ndarray
    T_b: np.ndarray
    t: np.ndarray
    offset: float
    estimated: bool


def _as_series(name, s) -> PoseSeries:
    if not isinstance(s, PoseSeries) or s.t is None:
        raise ValueError(
            f"{name}: expected a PoseSeries with time stamps (e.g. from jaxcal.io.load_ethz)"
        )
    where = s.source or name  # the file, where the series came from one
    if len(s) < 3:
        raise ValueError(f"{where}: need at least 3 poses to interpolate, got {len(s)}")
    t = np.asarray(s.t, dtype=float)
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise ValueError(f"{where}: time stamps must be finite, t[{i}] = {float(t[i])!r}")
    if not np.all(np.diff(t) > 0):
        i = int(np.flatnonzero(~(np.diff(t) > 0))[0])
        raise ValueError(
            f"{where}: time stamps must be strictly increasing, but t[{i + 1}] = "
            f"{float(t[i + 1])!r} follows t[{i}] = {float(t[i])!r} (0-based pose index)"
        )
    return s


def interpolate_poses(series: PoseSeries, t_query, max_gap: float = 0.1):
    """Poses of ``series`` at ``t_query`` (s): slerp for rotations, linear for positions.

    Returns ``(T (K, 4, 4), valid (K,))``; ``valid`` is False outside the stream and where the two
    neighbouring samples are more than ``max_gap`` seconds apart.
    """
    s = _as_series("series", series)
    t_query = np.asarray(t_query, dtype=float)
    idx = np.clip(np.searchsorted(s.t, t_query) - 1, 0, len(s) - 2)
    t0, t1 = s.t[idx], s.t[idx + 1]
    valid = (t_query >= s.t[0]) & (t_query <= s.t[-1]) & (t1 - t0 <= max_gap)
    frac = np.clip((t_query - t0) / (t1 - t0), 0.0, 1.0)
    q = np.asarray(_quat_of(s.T[:, :3, :3]))
    qi = _slerp(q[idx], q[idx + 1], frac)
    p = (1.0 - frac)[:, None] * s.T[idx, :3, 3] + frac[:, None] * s.T[idx + 1, :3, 3]
    T = np.tile(np.eye(4), (len(t_query), 1, 1))
    T[:, :3, :3] = np.asarray(_matrix_of(qi))
    T[:, :3, 3] = p
    return T, valid


def _angular_speed(series: PoseSeries, grid: np.ndarray, max_gap: float) -> np.ndarray:
    T, _ = interpolate_poses(series, grid, max_gap=np.inf)
    ang = np.asarray(_step_angles(_quat_of(T[:, :3, :3])))
    return ang / np.diff(grid)


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    if width <= 1:
        return x
    return np.convolve(x, np.ones(width) / width, mode="same")


def estimate_time_offset(
    a: PoseSeries,
    b: PoseSeries,
    max_offset: float = 2.0,
    dt: float | None = None,
    smooth_s: float = 0.1,
) -> float:
    """Time offset (s) between two rigidly coupled streams from their angular-speed norms.

    ``|omega_a(t)| = |omega_b(t + offset)|`` holds whatever the rigid transform between the bodies
    (docs/io.md, 'Unsynchronised streams'; Furrer et al. FSR 2017). Both are resampled on a common
    grid, clipped at the 99th percentile, smoothed, and compared by the mean-removed normalised
    cross-correlation (which, unlike the plain one, does not favour large overlaps); the peak is
    refined by a parabola.
    """
    a, b = _as_series("a", a), _as_series("b", b)
    if dt is None:
        dt = float(min(np.median(np.diff(a.t)), np.median(np.diff(b.t))))
    lo = max(a.t[0], b.t[0] - max_offset)
    hi = min(a.t[-1], b.t[-1] + max_offset)
    if hi - lo < 10 * dt:
        raise ValueError("estimate_time_offset: the streams do not overlap in time")
    grid_a = np.arange(a.t[0], a.t[-1], dt)
    grid_b = np.arange(b.t[0], b.t[-1], dt)
    width = max(1, int(round(smooth_s / dt)))
    wa = _smooth(
        np.minimum(sa := _angular_speed(a, grid_a, np.inf), np.percentile(sa, 99.0)), width
    )
    wb = _smooth(
        np.minimum(sb := _angular_speed(b, grid_b, np.inf), np.percentile(sb, 99.0)), width
    )
    ta, tb = grid_a[:-1], grid_b[:-1]
    max_lag = int(np.ceil(max_offset / dt))
    # Candidate offset tau = (tb0 - ta0) + k dt: wb[j] pairs with wa[j + shift].
    base = tb[0] - ta[0]
    lags = np.arange(-max_lag, max_lag + 1)
    shift0 = int(round(base / dt))  # the lag that means tau = 0
    scores = np.full(lags.shape, -np.inf)
    for n, lag in enumerate(lags):
        shift = shift0 + lag
        ia = np.arange(len(wb)) + shift
        ok = (ia >= 0) & (ia < len(wa))
        if ok.sum() < 20:
            continue
        x, y = wa[ia[ok]], wb[ok]
        x, y = x - x.mean(), y - y.mean()
        den = np.sqrt((x * x).sum() * (y * y).sum())
        scores[n] = (x * y).sum() / den if den > 0 else -np.inf
    if not np.isfinite(scores).any():
        raise ValueError("estimate_time_offset: not enough overlap to correlate the streams")
    k = int(np.argmax(scores))
    frac = 0.0
    if 0 < k < len(lags) - 1 and np.isfinite(scores[k - 1]) and np.isfinite(scores[k + 1]):
        y0, y1, y2 = scores[k - 1], scores[k], scores[k + 1]
        den = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    shift = shift0 + lags[k] + frac
    # wb at tb[j] matches wa at ta[j + shift]: tb[j] = ta[j + shift] + tau.
    return float(tb[0] - (ta[0] + shift * dt))


def align_streams(
    a: PoseSeries,
    b: PoseSeries,
    offset: float | None = None,
    max_gap: float = 0.1,
    max_offset: float = 2.0,
) -> AlignedPoses:
    """Pair two pose streams: ``a`` interpolated (slerp) at ``b``'s stamps, after shifting ``a`` by
    the time offset (estimated by :func:`estimate_time_offset` when ``offset`` is None). Stamps
    where ``a`` has no samples within ``max_gap`` seconds on both sides are dropped."""
    b = _as_series("b", b)
    estimated = offset is None
    if estimated:
        offset = estimate_time_offset(a, b, max_offset=max_offset)
    T_a, valid = interpolate_poses(a, b.t - offset, max_gap=max_gap)
    if not valid.any():
        raise ValueError(
            "align_streams: no stamps of b fall inside a (check the offset and max_gap)"
        )
    return AlignedPoses(T_a[valid], b.T[valid], b.t[valid], float(offset), estimated)


def select_spread_poses(T, k: int, first: int = 0) -> np.ndarray:
    """Indices of ``k`` distinct poses spread out in orientation (greedy farthest-point on rotation
    angle); ties, such as a grid of positions at each of a few orientations, go to the pose
    farthest in position from those chosen.

    Well-spread poses give large, non-parallel relative rotations, the data hand-eye needs.
    """
    T = np.asarray(T, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"select_spread_poses: expected (N, 4, 4), got {T.shape}")
    n = len(T)
    if not 1 <= k <= n:
        raise ValueError(f"select_spread_poses: k must be in 1..{n}, got {k}")
    q = np.asarray(_quat_of(T[:, :3, :3]))
    p = T[:, :3, 3]

    def angle_to(i):
        return 2.0 * np.arccos(np.clip(np.abs(q @ q[i]), 0.0, 1.0))

    chosen = [first]
    dist, gap = angle_to(first), np.linalg.norm(p - p[first], axis=1)
    taken = np.zeros(n, bool)
    taken[first] = True
    for _ in range(k - 1):
        # Among the poses not taken, those within 1e-6 rad of the farthest orientation tie; the
        # farthest in position wins (a pose is never chosen twice).
        d = np.where(taken, -np.inf, dist)
        tied = ~taken & (d >= d.max() - 1e-6)
        nxt = int(np.argmax(np.where(tied, gap, -np.inf)))
        chosen.append(nxt)
        taken[nxt] = True
        dist = np.minimum(dist, angle_to(nxt))
        gap = np.minimum(gap, np.linalg.norm(p - p[nxt], axis=1))
    return np.asarray(chosen)
