"""The one base of every estimate jaxcal returns: the statistics all of them report, their summary
(one problem, or a batch) and a notebook display."""

from __future__ import annotations

import html
from typing import NamedTuple

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float, Int

from . import _status


class Statistics(NamedTuple):
    """What a solve reports about its estimate, by name (a pytree: passes through ``jit``/``vmap``
    and gains their leading batch dimensions).

    Attributes:
        covariance: ``(p, p)`` of the tangent of the estimate (rad, data's length unit), ``inf``
            variance on directions the data do not determine.
        std: ``(p,)`` square roots of its diagonal.
        rank, condition: of the information matrix ``J^T J`` at the estimate.
        noise_variance: ``s^2`` that scaled the covariance (estimated, or the caller's noise).
        num_steps: optimiser iterations (0 for closed forms).
        status_code: integer code of :mod:`jaxcal.solve.status`.
    """

    covariance: Array
    std: Array
    rank: Array
    condition: Array
    noise_variance: Array
    num_steps: Array
    status_code: Array

    @classmethod
    def of(
        cls, sol, *, status_code=None, noise_variance=None, covariance=None, std=None
    ) -> Statistics:
        """From a :class:`jaxcal.solve.Solution` (or any result), with the entries a caller has
        computed otherwise (a combined status, noise in the data's unit, a covariance in another
        chart) replaced."""
        return cls(
            covariance=sol.covariance if covariance is None else covariance,
            std=sol.std if std is None else std,
            rank=sol.rank,
            condition=sol.condition,
            noise_variance=sol.noise_variance if noise_variance is None else noise_variance,
            num_steps=sol.num_steps,
            status_code=sol.status_code if status_code is None else status_code,
        )


class Result(_status.StatusResult):
    """Base of every result: an estimate (fields of the subclass) with the :class:`Statistics`.

    Arrays may carry leading batch dimensions (a batched or vmapped solve); ``summary()`` then
    counts the problems per status instead of printing each. In a notebook a result displays as its
    summary.

    Attributes (keyword-only in every subclass's constructor):
        covariance, std, rank, condition, noise_variance, num_steps, status_code: see
            :class:`Statistics`; ``status`` is the message of ``status_code``, ``ok`` whether it is
            0.
        unit: the data's length unit, for reports only (never used to convert).
    """

    covariance: Float[Array, "p p"] = eqx.field(kw_only=True)
    std: Float[Array, " p"] = eqx.field(kw_only=True)
    rank: Int[Array, ""] = eqx.field(kw_only=True)
    condition: Float[Array, ""] = eqx.field(kw_only=True)
    noise_variance: Float[Array, ""] = eqx.field(kw_only=True)
    num_steps: Int[Array, ""] = eqx.field(kw_only=True)
    status_code: Int[Array, ""] = eqx.field(kw_only=True)
    unit: str = eqx.field(static=True, default="", kw_only=True)

    @property
    def statistics(self) -> Statistics:
        """The common statistics by name."""
        return Statistics(
            self.covariance,
            self.std,
            self.rank,
            self.condition,
            self.noise_variance,
            self.num_steps,
            self.status_code,
        )

    @property
    def batched(self) -> bool:
        """True when the result holds a batch of problems (``status_code`` is not a scalar)."""
        return np.ndim(self.status_code) > 0

    def title(self) -> str:
        """What the result is, for the first line of :meth:`summary` (subclasses name
        themselves)."""
        return type(self).__name__

    def summary(self) -> str:
        """Readable table: the estimate with 1-sigma (rotations in degrees, lengths in ``unit``) and
        the statistics; for a batch, the number of problems per status."""
        if self.batched:
            return "\n".join([batch_summary(self.title(), self.status_code)] + self._batch_lines())
        return "\n".join(self._summary_lines())

    def _batch_lines(self) -> list[str]:
        """Extra lines of a batch's summary (after the counts per status); none by default."""
        return []

    def _summary_lines(self) -> list[str]:
        """Lines of the summary of one problem; the default lists the statistics only."""
        return [f"{self.title()}: {self.status}   steps: {int(self.num_steps)}", self.rank_line()]

    def rank_line(self, p: int | None = None) -> str:
        """``rank(J^T J): r of p   condition: c``; ``p`` defaults to the size of ``std`` (give it
        where ``std`` covers part of the unknowns)."""
        p = np.size(self.std) if p is None else p
        return f"rank(J^T J): {int(self.rank)} of {p}   condition: {float(self.condition):.3g}"

    def _repr_pretty_(self, printer, cycle: bool) -> None:  # IPython text display
        printer.text(f"{type(self).__name__}(...)" if cycle else self.summary())

    def _repr_html_(self) -> str:  # Jupyter display
        return f"<pre>{html.escape(self.summary())}</pre>"


def batch_summary(title: str, status_code) -> str:
    """``title: batch of N problems`` then one line per status with its count."""
    code = np.asarray(status_code)
    codes, counts = np.unique(code, return_counts=True)
    lines = [f"{title}: batch of {code.size} problems"]
    lines += [f"  {n:6d} x {_status.message(c)}" for c, n in zip(codes, counts, strict=True)]
    return "\n".join(lines)


def value_line(name: str, value, std=(), fmt: str = "{:.6g}", unit: str = "") -> str:
    """``name (unit): v1 ± s1  v2 ± s2 ...`` (the ``±`` only where ``std`` has one entry per
    value)."""
    v = np.ravel(np.asarray(value))
    s = np.ravel(np.asarray(std))
    u = f" {unit}" if unit else ""
    if s.size == v.size:
        return f"{name}{u}: " + "  ".join(
            f"{fmt.format(a)} ± {b:.3g}" for a, b in zip(v, s, strict=True)
        )
    return f"{name}{u}: " + "  ".join(fmt.format(a) for a in v)


def pose_lines(header: str, T, std, unit: str = "", matrix: bool = True) -> list[str]:
    """``header`` (e.g. ``"X ="``), then a pose ``T`` (4, 4) with the 1-sigma ``std`` (6,) of its
    right-perturbation tangent ``[rotation (rad), translation]``: the matrix, quaternion ``(w x y
    z)``, translation, and the 1-sigma in degrees and ``unit`` about and along the pose's own
    axes."""
    from ..lie import _se3 as se3

    u = unit or "length units"
    T = np.asarray(T)
    s = np.ravel(np.asarray(std))
    s = s if s.size == 6 else np.full(6, np.nan)
    q, t = (np.asarray(a) for a in se3.to_qt(T))
    lines = [header] if header else []
    if matrix:
        lines += ["  [" + " ".join(f"{v: .6f}" for v in row) + "]" for row in T]
    lines.append("  quaternion (w x y z): " + " ".join(f"{v: .6f}" for v in q))
    lines.append(f"  xyz ({u}): " + " ".join(f"{v: .6f}" for v in t))
    lines.append(
        "  1-sigma rotation (deg, own axes): " + " ".join(f"{v:.4g}" for v in np.degrees(s[:3]))
    )
    lines.append(f"  1-sigma translation ({u}, own axes): " + " ".join(f"{v:.4g}" for v in s[3:]))
    return lines
