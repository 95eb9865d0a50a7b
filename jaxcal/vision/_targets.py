"""Calibration targets: chessboard, ChArUco board and circle grid, with their 3-D point
coordinates."""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float

__all__ = ["Target", "chessboard", "charuco", "circle_grid", "parse_target"]


class Target(eqx.Module):
    """A planar target: ``points`` ``(P, 3)`` in the target frame (``z = 0`` on the board plane).

    Point ``j`` is the one the detector reports with id ``j`` (see :func:`jaxcal.vision.detect`).
    ``rows``/``cols`` count squares (chessboard, ChArUco) or circles (circle grid); lengths are in
    the unit the caller gave (metres for the shipped data).
    """

    points: Float[Array, "P 3"]
    kind: str = eqx.field(static=True)
    rows: int = eqx.field(static=True)
    cols: int = eqx.field(static=True)
    square: float = eqx.field(static=True)
    marker: float | None = eqx.field(static=True, default=None)
    dictionary: str | None = eqx.field(static=True, default=None)
    asymmetric: bool = eqx.field(static=True, default=False)

    @property
    def num_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def pattern_size(self) -> tuple[int, int]:
        """OpenCV's ``patternSize`` ``(points per row, points per column)`` of the detector."""
        if self.kind == "circle_grid":
            return (self.cols, self.rows)
        return (self.cols - 1, self.rows - 1)

    def __repr__(self) -> str:
        extra = (
            f", marker={self.marker}, dictionary={self.dictionary}"
            if self.kind == "charuco"
            else ""
        )
        return (
            f"Target({self.kind}, rows={self.rows}, cols={self.cols}, "
            f"square={self.square}{extra}, P={self.num_points})"
        )


def _check_grid(fn: str, rows, cols, square, min_size: int):
    for name, v in (("rows", rows), ("cols", cols)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < min_size:
            raise ValueError(f"{fn}: {name} must be an integer >= {min_size}, got {v!r}")
    if not np.isfinite(square) or square <= 0:
        raise ValueError(f"{fn}: square must be a positive length, got {square!r}")


def _inner_corners(rows: int, cols: int, square: float) -> np.ndarray:
    # Row-major over the (rows-1) x (cols-1) interior corners, x along a row (OpenCV's order).
    i, j = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    pts = np.stack([j.ravel() * square, i.ravel() * square, np.zeros(i.size)], -1)
    return pts.astype(np.float64)


def chessboard(rows: int, cols: int, square: float) -> Target:
    """Chessboard of ``rows x cols`` squares of side ``square``: ``(rows-1)*(cols-1)`` interior
    corners, origin at the first corner the detector reports, ``x`` along its rows."""
    _check_grid("chessboard", rows, cols, square, 3)
    return Target(
        _inner_corners(rows, cols, float(square)), "chessboard", int(rows), int(cols), float(square)
    )


def charuco(
    rows: int, cols: int, square: float, marker: float, dictionary: str = "DICT_6X6_250"
) -> Target:
    """ChArUco board of ``rows x cols`` squares (``cv2.aruco.CharucoBoard((cols, rows), ...)``),
    ArUco markers of side ``marker`` from ``dictionary`` (an ``cv2.aruco`` name). Points are the
    ``(rows-1)*(cols-1)`` chessboard corners by ChArUco id: the board frame has its origin at the
    outer corner of the board, ``x`` along the columns, so corner ``j`` sits at
    ``((j % (cols-1) + 1) * square, (j // (cols-1) + 1) * square, 0)``."""
    _check_grid("charuco", rows, cols, square, 2)
    if not np.isfinite(marker) or not 0 < marker < square:
        raise ValueError(
            f"charuco: marker must be a positive length below square ({square}), got {marker!r}"
        )
    if not isinstance(dictionary, str) or not dictionary.startswith("DICT_"):
        raise ValueError(
            f"charuco: dictionary must be an OpenCV name such as 'DICT_6X6_250', got {dictionary!r}"
        )
    pts = _inner_corners(rows, cols, float(square))
    pts[:, :2] += float(square)
    return Target(pts, "charuco", int(rows), int(cols), float(square), float(marker), dictionary)


def circle_grid(rows: int, cols: int, spacing: float, asymmetric: bool = False) -> Target:
    """Grid of ``rows x cols`` circle centres, ``spacing`` apart (``cv2.findCirclesGrid`` with
    ``patternSize = (cols, rows)``). Asymmetric grids (``CALIB_CB_ASYMMETRIC_GRID``) shift every
    other row by half a period: centre ``(i, j)`` at ``((2 j + i % 2) * spacing, i * spacing,
    0)``."""
    _check_grid("circle_grid", rows, cols, spacing, 2)
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    i, j = i.ravel(), j.ravel()
    x = (2 * j + i % 2) * spacing if asymmetric else j * spacing
    pts = np.stack([x, i * spacing, np.zeros(i.size)], -1).astype(np.float64)
    return Target(
        pts, "circle_grid", int(rows), int(cols), float(spacing), asymmetric=bool(asymmetric)
    )


def parse_target(spec: str) -> Target:
    """Target from a command-line spec: ``charuco:ROWSxCOLS:SQUARE:MARKER:DICT``,
    ``chessboard:ROWSxCOLS:SQUARE``, ``circles:ROWSxCOLS:SPACING[:asymmetric]`` (lengths as
    given)."""
    parts = spec.split(":")
    kind = parts[0].lower()
    try:
        rows, cols = (int(v) for v in parts[1].lower().split("x"))
        if kind == "charuco" and len(parts) == 5:
            return charuco(rows, cols, float(parts[2]), float(parts[3]), parts[4])
        if kind == "chessboard" and len(parts) == 3:
            return chessboard(rows, cols, float(parts[2]))
        if kind in ("circles", "circle_grid") and len(parts) in (3, 4):
            asym = len(parts) == 4 and parts[3].lower().startswith("asym")
            return circle_grid(rows, cols, float(parts[2]), asymmetric=asym)
    except (IndexError, ValueError) as exc:
        raise ValueError(f"target spec {spec!r}: {exc}") from None
    raise ValueError(
        f"target spec {spec!r}: expected charuco:ROWSxCOLS:SQUARE:MARKER:DICT, "
        f"chessboard:ROWSxCOLS:SQUARE "
        "or circles:ROWSxCOLS:SPACING[:asymmetric]"
    )
