"""Pose and point files in jaxcal's formats (docs/io.md) (CSV with header, JSON), with errors that
name the file, line and column of a bad value."""

from __future__ import annotations

import codecs
import csv
import dataclasses
import io
import json
import math
from pathlib import Path

import numpy as np

from .. import _checks
from ..lie import _so3 as so3

_QUAT_COLUMNS = ("x", "y", "z", "qw", "qx", "qy", "qz")
_MATRIX_COLUMNS = tuple(f"m{i}{j}" for i in range(4) for j in range(4))
_UNIT_TOL = 1e-3  # |q| - 1 beyond this is a corrupt quaternion, not rounding
_ORTHO_TOL = _checks.POSE_TOL  # |R^T R - I| beyond this is not a rotation matrix, below it rounding


@dataclasses.dataclass(frozen=True)
class PoseSeries:
    """Poses read from a file.

    Attributes:
        T: ``(N, 4, 4)`` poses (``T_a_b``: frame b in frame a, as the file's columns say).
        t: ``(N,)`` time stamps in seconds, or ``None`` when the file has none.
        unit: the length unit of the translations (``"mm"``, ``"m"``, or ``""`` when unknown).
        source: the file it came from.
        input_correction: largest Frobenius change made to a stored matrix when snapping it onto
            SE(3) (rotation blocks printed to 6 digits or stored in float32 are off by about 1e-6);
            quaternion rows are normalised instead and count 0.
    """

    T: np.ndarray
    t: np.ndarray | None = None
    unit: str = ""
    source: str = ""
    input_correction: float = 0.0

    def __len__(self) -> int:
        return len(self.T)

    def __array__(self, dtype=None, copy=None):
        return self.T if dtype is None else self.T.astype(dtype)


class PoseFileError(ValueError):
    """A pose or point file could not be read; the message names the file, line and column."""


def _where(path, line, column=None) -> str:
    col = f", column {column}" if column is not None else ""
    return f"{path}: line {line}{col}"


def _read_text(path) -> str:
    """The text of a UTF-8 file (a leading byte-order mark, as Excel's "CSV UTF-8" writes, is
    dropped); a :class:`PoseFileError` naming the file when it is missing, a directory or not UTF-8
    (with the line of the first bad byte)."""
    path = Path(path)
    if not path.exists():
        raise PoseFileError(f"{path}: no such file")
    if path.is_dir():
        raise PoseFileError(f"{path}: is a directory, expected a file")
    data = path.read_bytes()
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8) :]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise PoseFileError(
            f"{_where(path, line)}: not UTF-8 text (byte 0x{data[exc.start]:02x}); save the file "
            "as UTF-8"
        ) from None


def _csv_rows(path) -> list[tuple[int, list[str]]]:
    """``[(line, cells)]`` of a CSV file (:func:`_read_text`), without blank or whitespace-only
    lines and ``#`` comments; one empty field after a trailing comma is dropped."""
    rows = []
    for i, row in enumerate(csv.reader(io.StringIO(_read_text(path), newline=""))):
        if not any(c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        if len(row) > 1 and not row[-1].strip():
            row = row[:-1]
        rows.append((i + 1, row))
    return rows


def _parse_float(path, line, col_name, text) -> float:
    try:
        value = float(text)
    except ValueError:
        raise PoseFileError(
            f"{_where(path, line, col_name)}: not a number: {text.strip()!r}"
        ) from None
    if not math.isfinite(value):
        raise PoseFileError(f"{_where(path, line, col_name)}: not finite: {text.strip()!r}")
    return value


def _unit_quaternion(path, line, q: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > _UNIT_TOL:
        raise PoseFileError(
            f"{_where(path, line, 'qw..qz')}: quaternion is not unit (norm {n:.6f})"
        )
    return q / n


def poses_from_quaternions(q: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """``(N, 4, 4)`` poses from ``(N, 4)`` unit quaternions ``(w, x, y, z)`` and ``(N, 3)``
    positions."""
    T = np.tile(np.eye(4), (len(q), 1, 1))
    T[:, :3, :3] = np.asarray(so3.to_matrix(np.asarray(q, dtype=float)))
    T[:, :3, 3] = xyz
    return T


def _check_matrix(T: np.ndarray, where_rotation: str, where_bottom: str) -> np.ndarray:
    """The pose snapped onto SE(3) (nearest rotation, exact bottom row) when it is rigid within
    ``_ORTHO_TOL``; else a :class:`PoseFileError` starting with ``where_rotation`` (or
    ``where_bottom``): the file, line and columns."""
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if err > _ORTHO_TOL or det <= 0 or abs(det - 1.0) > _ORTHO_TOL:
        raise PoseFileError(
            f"{where_rotation}: rotation block is not orthonormal with det +1 "
            f"(|R^T R - I| = {err:.2e}, det = {det:.6f}; tolerance {_ORTHO_TOL:g})"
        )
    if np.abs(T[3] - [0, 0, 0, 1]).max() > _ORTHO_TOL:
        raise PoseFileError(f"{where_bottom}: bottom row is not [0, 0, 0, 1]")
    return _checks.nearest_rigid(T)


def _correction(raw: list, fixed: np.ndarray) -> float:
    return float(np.sqrt(np.sum((fixed - np.stack(raw)) ** 2, axis=(-2, -1))).max()) if raw else 0.0


def _columns_for_width(width: int) -> tuple[str, ...] | None:
    return {
        7: _QUAT_COLUMNS,
        8: ("t", *_QUAT_COLUMNS),
        16: _MATRIX_COLUMNS,
        17: ("t", *_MATRIX_COLUMNS),
    }.get(width)


def _is_header(row: list[str]) -> bool:
    try:
        [float(c) for c in row]
    except ValueError:
        return True
    return False


def load_poses(path, unit: str | None = None) -> PoseSeries:
    """Read poses from a CSV or JSON file (docs/io.md, 'Pose files').

    CSV: a header naming the columns ``x,y,z,qw,qx,qy,qz`` (optionally a leading ``t`` in seconds)
    or ``m00..m33`` (row-major matrix); without a header the column count (7, 8, 16 or 17) decides.
    A sidecar ``<file>.meta.json`` (``{"unit": "mm"}``, written by ``jaxcal collect``) gives the
    unit. JSON: ``{"unit": "mm", "poses": [[[4x4]], ...], "t": [...]?}``.

    Args:
        unit: the length unit of the file. CSV files carry none, so this names it; for JSON it must
            agree with the file's own ``"unit"`` (nothing is ever converted silently).

    Matrices whose rotation block is within 1e-3 of orthonormal (rounded prints, float32 exports)
    are snapped onto SE(3); the largest change is ``input_correction``.

    Raises:
        PoseFileError (a ``ValueError``): naming the file, line and column of the first bad value.
    """
    path = Path(path)
    if path.suffix.lower() == ".json":
        return _load_json(path, unit)
    return _load_csv(path, unit)


def _unit_of(where, doc: dict) -> str:
    """``doc["unit"]``: ``""`` when absent or null, else it must be a string."""
    unit = doc.get("unit")
    if unit is None:
        return ""
    if not isinstance(unit, str):
        raise PoseFileError(f'{where}: "unit" must be a string such as "mm" or "m", got {unit!r}')
    return unit


def _sidecar_unit(path: Path) -> str:
    """Unit from ``<file>.meta.json`` written beside CSV files by the recorders' collectors."""
    meta = path.with_name(path.name + ".meta.json")
    if not meta.is_file():
        return ""
    try:
        doc = json.loads(_read_text(meta))
    except json.JSONDecodeError:
        raise PoseFileError(f"{meta}: invalid JSON sidecar") from None
    if not isinstance(doc, dict):
        raise PoseFileError(f"{meta}: invalid JSON sidecar (expected an object)")
    return _unit_of(meta, doc)


def _csv_unit(path: Path, unit: str | None) -> str:
    """The unit a CSV file states (its sidecar's, ``""`` for none), which must agree with the
    caller's ``unit``."""
    file_unit = _sidecar_unit(path)
    if unit is not None and file_unit and unit != file_unit:
        raise PoseFileError(
            f"{path}: sidecar unit is {file_unit!r}, caller asked for {unit!r} (no silent "
            f"conversion)"
        )
    return file_unit


def _load_csv(path: Path, unit: str | None) -> PoseSeries:
    file_unit = _csv_unit(path, unit)  # checked against the caller's unit
    unit = unit or file_unit
    rows = _csv_rows(path)
    if not rows:
        raise PoseFileError(f"{path}: no poses in file")
    first_line, first = rows[0]
    if _is_header(first):
        columns = tuple(c.strip().lower() for c in first)
        rows = rows[1:]
        if set(columns) >= set(_QUAT_COLUMNS):
            kind = "quat"
        elif set(columns) >= set(_MATRIX_COLUMNS):
            kind = "matrix"
        else:
            raise PoseFileError(
                f"{_where(path, first_line)}: header {','.join(columns)!r} names neither "
                f"{','.join(_QUAT_COLUMNS)} nor m00..m33"
            )
    else:
        columns = _columns_for_width(len(first))
        if columns is None:
            raise PoseFileError(
                f"{_where(path, first_line)}: {len(first)} columns without a header; expected 7 "
                "(x,y,z,qw,qx,qy,qz), 8 (t first), 16 (m00..m33) or 17 (t first)"
            )
        kind = "quat" if "qw" in columns else "matrix"
    has_t = "t" in columns
    poses, quats, stamps, raw = [], [], [], []
    for line, row in rows:
        if len(row) != len(columns):
            raise PoseFileError(
                f"{_where(path, line)}: {len(row)} values, header has {len(columns)}"
            )
        values = {
            name: _parse_float(path, line, name, text)
            for name, text in zip(columns, row, strict=True)
        }
        if kind == "quat":
            q = np.array([values["qw"], values["qx"], values["qy"], values["qz"]])
            quats.append(_unit_quaternion(path, line, q))
            poses.append([values["x"], values["y"], values["z"]])
        else:
            T = np.array([values[c] for c in _MATRIX_COLUMNS]).reshape(4, 4)
            raw.append(T)
            poses.append(
                _check_matrix(T, _where(path, line, "m00..m22"), _where(path, line, "m30..m33"))
            )
        if has_t:
            stamps.append(values["t"])
    if not poses:
        raise PoseFileError(f"{path}: no poses in file")
    T = (
        poses_from_quaternions(np.stack(quats), np.asarray(poses))
        if kind == "quat"
        else np.stack(poses)
    )
    t = np.asarray(stamps) if has_t else None
    return PoseSeries(T, t, unit or "", str(path), _correction(raw, T) if kind == "matrix" else 0.0)


def _load_json(path: Path, unit: str | None) -> PoseSeries:
    try:
        doc = json.loads(_read_text(path))
    except json.JSONDecodeError as exc:
        raise PoseFileError(
            f"{_where(path, exc.lineno, exc.colno)}: invalid JSON: {exc.msg}"
        ) from None
    if not isinstance(doc, dict) or "poses" not in doc:
        raise PoseFileError(f"{path}: expected an object with a 'poses' list")
    file_unit = _unit_of(path, doc)
    if unit is not None and file_unit and unit != file_unit:
        raise PoseFileError(
            f"{path}: file unit is {file_unit!r}, caller asked for {unit!r} (no silent conversion)"
        )
    if not isinstance(doc["poses"], list):
        raise PoseFileError(f"{path}: 'poses' must be a list of 4x4 matrices")
    poses, raw = [], []
    for i, M in enumerate(doc["poses"]):
        try:
            T = np.asarray(M, dtype=float)
        except (TypeError, ValueError):
            raise PoseFileError(f"{path}: poses[{i}]: not a numeric 4x4 matrix") from None
        if T.shape != (4, 4):
            raise PoseFileError(f"{path}: poses[{i}]: expected 4x4, got shape {T.shape}")
        if not np.all(np.isfinite(T)):
            raise PoseFileError(f"{path}: poses[{i}]: contains NaN or infinity")
        raw.append(T)
        poses.append(_check_matrix(T, f"{path}: poses[{i}]", f"{path}: poses[{i}]"))
    if not poses:
        raise PoseFileError(f"{path}: no poses in file")
    try:
        t = np.asarray(doc["t"], dtype=float) if "t" in doc else None
    except (TypeError, ValueError):
        raise PoseFileError(f"{path}: 't' must be a list of numbers (seconds)") from None
    if t is not None and t.ndim != 1:
        raise PoseFileError(
            f"{path}: 't' must be a flat list of numbers (seconds), got a nested list of shape "
            f"{t.shape}"
        )
    if t is not None and len(t) != len(poses):
        raise PoseFileError(f"{path}: 't' has {len(t)} stamps for {len(poses)} poses")
    if t is not None and not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise PoseFileError(f"{path}: t[{i}]: not finite: {float(t[i])!r}")
    T = np.stack(poses)
    return PoseSeries(T, t, file_unit or unit or "", str(path), _correction(raw, T))


def save_poses(path, T, t=None, unit: str = "", fmt: str | None = None) -> None:
    """Write poses ``(N, 4, 4)`` (and optional stamps ``t`` in s) as CSV (``x,y,z,qw,qx,qy,qz``,
    quaternion ``w >= 0``, full precision) or JSON (by the suffix, or ``fmt="csv"|"json"``).
    ``unit``: in the JSON document, or for a CSV in a sidecar ``<file>.meta.json`` (what
    :func:`load_poses` reads back; it was dropped for CSV files)."""
    path = Path(path)
    T = np.asarray(T, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"save_poses: expected poses of shape (N, 4, 4), got {T.shape}")
    fmt = fmt or ("json" if path.suffix.lower() == ".json" else "csv")
    if t is not None:
        t = np.asarray(t, dtype=float)
        if t.shape != (len(T),):
            raise ValueError(f"save_poses: {t.size} stamps for {len(T)} poses")
    if fmt == "json":
        doc = {"unit": unit, "poses": T.tolist()}
        if t is not None:
            doc["t"] = t.tolist()
        path.write_text(json.dumps(doc))
        return
    meta = path.with_name(path.name + ".meta.json")
    if unit:
        meta.write_text(json.dumps({"unit": unit}))
    elif meta.is_file():  # a stale sidecar would lend the new file its unit
        meta.unlink()
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow((["t"] if t is not None else []) + list(_QUAT_COLUMNS))
        quats = np.asarray(so3.from_matrix(T[:, :3, :3]))  # w >= 0
        for i, Ti in enumerate(T):
            row = [*Ti[:3, 3], *quats[i]]
            w.writerow(
                ([repr(float(t[i]))] if t is not None else []) + [repr(float(v)) for v in row]
            )


def load_points(path, unit: str | None = None) -> np.ndarray:
    """Read points ``(N, 3)`` from a CSV file with columns ``x,y,z`` (header optional).

    Args:
        unit: the length unit the caller expects; a sidecar ``<file>.meta.json`` (``{"unit":
            "mm"}``, written by ``jaxcal collect``) must agree with it (nothing is converted
            silently).
    """
    return read_points(path, unit)[0]


def read_points(path, unit: str | None = None) -> tuple[np.ndarray, str]:
    """:func:`load_points` and the unit the file states (its sidecar's, ``""`` for none), read
    once (the CLI needs both)."""
    path = Path(path)
    file_unit = _csv_unit(path, unit)
    rows = _csv_rows(path)
    if rows and _is_header(rows[0][1]):
        cols = [c.strip().lower() for c in rows[0][1]]
        if cols[:3] != ["x", "y", "z"]:
            raise PoseFileError(
                f"{_where(path, rows[0][0])}: expected header x,y,z, got {','.join(cols)!r}"
            )
        rows = rows[1:]
    pts = []
    for line, row in rows:
        if len(row) < 3:
            raise PoseFileError(f"{_where(path, line)}: expected 3 values x,y,z, got {len(row)}")
        pts.append(
            [
                _parse_float(path, line, name, text)
                for name, text in zip("xyz", row[:3], strict=True)
            ]
        )
    if not pts:
        raise PoseFileError(f"{path}: no points in file")
    return np.asarray(pts), file_unit
