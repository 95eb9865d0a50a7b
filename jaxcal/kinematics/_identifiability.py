"""Which parameters the data determine: an ordered rank-revealing QR of the unit-scaled
identification Jacobian, and the observability indices of Borm & Menq (1991) / Nahvi & Hollerbach
(1996). Eager numpy only (it runs once, outside ``jit``, to decide the unknowns)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Identifiability(NamedTuple):
    """Outcome of :func:`rank_revealing`.

    Attributes:
        kept: indices of the columns kept (in the priority order they were tested).
        dropped: ``{index: reason}`` of the columns the data cannot separate from the kept ones.
        indices: observability indices of the kept columns: ``O1`` (geometric mean of the singular
            values over ``sqrt(m)``), ``O2`` (``s_min / s_max``), ``O3`` (``s_min``), ``O4`` (noise
            amplification ``s_min^2 / s_max``), ``O5`` (``1 / sum(1 / s_i)``), ``condition``.
    """

    kept: tuple[int, ...]
    dropped: dict[int, str]
    indices: dict[str, float]


def observability_indices(J: np.ndarray) -> dict[str, float]:
    """Observability indices of a (unit-scaled) identification Jacobian ``J`` (m, L)."""
    J = np.asarray(J, dtype=np.float64)
    m = J.shape[0]
    if J.shape[1] == 0:
        return {"O1": 0.0, "O2": 0.0, "O3": 0.0, "O4": 0.0, "O5": 0.0, "condition": float("inf")}
    s = np.linalg.svd(J, compute_uv=False)
    smin, smax = float(s[-1]), float(s[0])
    with np.errstate(divide="ignore"):
        o1 = float(np.exp(np.mean(np.log(s))) / np.sqrt(m)) if smin > 0 else 0.0
        o5 = float(1.0 / np.sum(1.0 / s)) if smin > 0 else 0.0
    return {
        "O1": o1,
        "O2": smin / smax,
        "O3": smin,
        "O4": smin * smin / smax,
        "O5": o5,
        "condition": smax / smin if smin > 0 else float("inf"),
    }


def rank_revealing(
    J: np.ndarray, names: list[str], order: list[int] | None = None, rank_tol: float = 1e-8
) -> Identifiability:
    """Keep, in ``order``, each column of ``J`` (m, P) that is not (numerically) a combination of
    the columns kept before it.

    Columns are scaled to unit norm first (so lengths and angles compare); a column whose component
    orthogonal to the kept ones is below ``rank_tol`` is dropped, with a reason naming the kept
    parameters it is a combination of. This is QR with the pivot order given by the caller's
    priority (base and tool frames before link parameters), so the parameters reported as redundant
    are the conventional ones rather than whichever a numerical pivot picks.
    """
    J = np.asarray(J, dtype=np.float64)
    m, P = J.shape
    order = list(range(P)) if order is None else list(order)
    norms = np.linalg.norm(J, axis=0)
    scale = np.where(norms > 0, norms, 1.0)
    Js = J / scale
    big = norms.max() if P else 0.0
    Q = np.zeros((m, 0))
    kept: list[int] = []
    dropped: dict[int, str] = {}
    for j in order:
        if norms[j] <= 1e-14 * max(big, 1e-300):
            dropped[j] = "has no effect on the measurements"
            continue
        v = Js[:, j].copy()
        for _ in range(2):  # Gram-Schmidt twice: orthogonal to working precision
            v -= Q @ (Q.T @ v)
        r = np.linalg.norm(v)
        if r > rank_tol:
            Q = np.concatenate([Q, (v / r)[:, None]], 1)
            kept.append(j)
            continue
        # Which kept parameters it duplicates: least-squares combination of their columns.
        c, *_ = np.linalg.lstsq(Js[:, kept], Js[:, j], rcond=None)
        big_c = np.abs(c) > 0.05 * np.abs(c).max() if c.size else np.zeros(0, bool)
        partners = [names[kept[i]] for i in np.argsort(-np.abs(c)) if big_c[i]][:4]
        dropped[j] = "redundant with " + ", ".join(partners) if partners else "not determined"
    return Identifiability(tuple(kept), dropped, observability_indices(Js[:, kept]))
