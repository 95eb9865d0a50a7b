"""PNG plots of calibration results, for library code, notebooks and the command line.

Every figure is built on matplotlib's object API (:class:`matplotlib.figure.Figure` with an Agg
canvas attached), never through ``pyplot``: plotting here neither switches the user's backend (a
notebook's inline or widget backend stays as it is) nor registers figures with pyplot's window
manager. :func:`figure` and :func:`save` are the two primitives the plots below share; code that
draws its own figure uses them the same way (``fig, axes = figure(1, 2)``, draw, ``save(fig,
path)``).

Angles are drawn in degrees, lengths in the data's own unit (named by ``unit``).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

__all__ = [
    "figure",
    "save",
    "hand_eye_pose_residuals",
    "plot_hand_eye_residuals",
    "plot_calibration",
    "plot_sweep",
    "plot_kinematic_residuals",
]


def figure(nrows: int = 1, ncols: int = 1, **kwargs):
    """A new ``Figure`` (Agg canvas, not known to pyplot) and its axes, as ``plt.subplots`` returns
    them: ``(fig, axes)``; ``kwargs`` go to ``Figure`` (``figsize``, ``dpi``) or, for ``sharex``,
    ``sharey``, ``squeeze``, ``width_ratios``, ``height_ratios``, ``subplot_kw`` and
    ``gridspec_kw``, to ``Figure.subplots``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    grid = {
        k: kwargs.pop(k)
        for k in (
            "sharex",
            "sharey",
            "squeeze",
            "width_ratios",
            "height_ratios",
            "subplot_kw",
            "gridspec_kw",
        )
        if k in kwargs
    }
    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **grid)


def save(fig, path, dpi: int = 110) -> str:
    """Lay out ``fig`` and write it to ``path`` (PNG unless the suffix says otherwise); returns
    ``str(path)``."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    return str(path)


def hand_eye_pose_residuals(T_base_gripper, T_cam_target, X, setup: str = "eye_in_hand"):
    """Per-station residuals of a hand-eye solution: rotation angle (rad) and translation distance
    between each measured ``T_cam_target`` and the one predicted from ``X`` and the mean target pose
    ``Y`` (``G_i X C_i = Y``, ``G = T_base_gripper`` or its inverse for eye-to-hand).
    Returns ``(angle (N,), distance (N,))`` numpy arrays."""
    from .lie import se3, so3

    G = np.asarray(T_base_gripper, float)
    if setup == "eye_to_hand":
        G = np.asarray(se3.inverse(G))
    C = np.asarray(T_cam_target, float)
    Yi = G @ np.asarray(X) @ C
    Y = np.asarray(se3.from_qt(so3.average(so3.from_matrix(Yi[:, :3, :3])), Yi[:, :3, 3].mean(0)))
    pred = np.asarray(se3.inverse(np.asarray(X))) @ np.asarray(se3.inverse(G)) @ Y
    ang, dist = se3.distance(pred, C)
    return np.asarray(ang), np.asarray(dist)


def _inlier_colors(result, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(inliers (n,) bool, bar colours)``: ``result.inliers`` where it matches, else all True."""
    inl = getattr(result, "inliers", None)
    inl = np.ones(n, bool) if inl is None or np.shape(inl) != (n,) else np.asarray(inl, bool)
    return inl, np.where(inl, "tab:blue", "tab:red")


def _unit_label(unit: str) -> str:
    return f" ({unit})" if unit else ""


def plot_hand_eye_residuals(
    T_base_gripper,
    T_cam_target,
    result,
    path,
    setup: str = "eye_in_hand",
    unit: str = "",
    title: str = "",
) -> str:
    """Bar plots of the per-station rotation (deg) and translation residuals of ``result.X``
    (rejected stations, ``result.inliers`` False, in red). Returns ``str(path)``."""
    ang, dist = hand_eye_pose_residuals(T_base_gripper, T_cam_target, result.X, setup)
    fig, axes = figure(2, 1, figsize=(9, 5), sharex=True)
    idx = np.arange(len(ang))
    _, colors = _inlier_colors(result, len(ang))
    axes[0].bar(idx, np.degrees(ang), color=colors)
    axes[0].set_ylabel("rotation (deg)")
    axes[1].bar(idx, dist, color=colors)
    axes[1].set_ylabel(f"translation{_unit_label(unit)}")
    axes[1].set_xlabel("station")
    fig.suptitle(title or f"hand-eye residuals per station ({result.method}; red: rejected)")
    for ax in axes:
        ax.grid(True, axis="y", alpha=0.3)
    return save(fig, path)


def _per_measurement(residuals, result):
    """``(angle_rad (N,), distance (N,))`` from an explicit ``residuals`` or ``result.residuals``,
    or ``None``. Accepts the pair or an ``(N, 6)`` tangent array ``[rotation (rad),
    translation]``."""
    if residuals is None:
        residuals = getattr(result, "residuals", None)
    if residuals is None:
        return None
    if isinstance(residuals, (tuple, list)) and len(residuals) == 2:
        ang, dist = (np.asarray(a, float).reshape(-1) for a in residuals)
        if ang.shape != dist.shape:
            raise ValueError(
                f"plot_calibration: {ang.size} rotation but {dist.size} translation residuals"
            )
        return ang, dist
    r = np.asarray(residuals, float)
    if r.ndim != 2 or r.shape[1] != 6:
        raise ValueError(
            "plot_calibration: residuals must be (angles (N,), distances (N,)) or an (N, 6) array "
            f"[rotation (rad), translation], got shape {r.shape}"
        )
    return np.linalg.norm(r[:, :3], axis=1), np.linalg.norm(r[:, 3:], axis=1)


def plot_calibration(
    result, path, *, residuals=None, unit: str | None = None, title: str = ""
) -> str:
    """PNG of a hand-eye-family result (AX=XB, AX=YB or AXB=YCZ): what it determined and how well.

    Right column, always: the 1-sigma of every unknown (``X``, ``Y``, ``Z`` as solved), rotation in
    degrees and translation in the length unit, one bar per axis of the unknown's own frame
    (right-perturbation tangent); directions the data do not determine are marked "undetermined".
    Left column, when per-measurement residuals are known: rotation (deg) and translation residual
    per measurement, rejected ones (``result.inliers`` False) in red, the RMS dashed.

    Args:
        result: one (not batched) :class:`jaxcal.handeye.CalibrationResult`.
        path: PNG file to write.
        residuals: per-measurement residuals, ``(angle_rad (N,), distance (N,))`` or an ``(N, 6)``
        array
            ``[rotation (rad), translation]``; default ``result.residuals`` where the result carries
            one, else only the 1-sigma are drawn.
        unit: length unit for the labels; default ``result.unit``.
        title: figure title; default names the method and status.

    Returns:
        ``str(path)``.
    """
    code = np.asarray(result.status_code)
    if code.ndim > 0:
        raise ValueError(
            f"plot_calibration: plots one problem; got a batch of {code.size} (index it first)"
        )
    unit = result.unit if unit is None else unit
    ulabel = _unit_label(unit)
    per = _per_measurement(residuals, result)
    names = [name for name, _ in result.unknowns()]
    std = np.asarray(result.std, float)
    if std.size != 6 * len(names):
        raise ValueError(f"plot_calibration: {std.size} standard deviations for unknowns {names}")
    ncol = 2 if per is not None else 1
    fig, axes = figure(2, ncol, figsize=(5.5 * ncol + 1.5, 5.5), squeeze=False)
    if per is not None:
        ang, dist = per
        idx = np.arange(ang.size)
        inl, colors = _inlier_colors(result, ang.size)
        for ax, values, label in (
            (axes[0, 0], np.degrees(ang), "rotation residual (deg)"),
            (axes[1, 0], dist, f"translation residual{ulabel}"),
        ):
            ax.bar(idx, values, color=colors)
            ax.axhline(
                float(np.sqrt(np.mean(values[inl] ** 2))) if inl.any() else 0.0,
                color="k",
                ls="--",
                lw=1,
                label="RMS",
            )
            ax.set_ylabel(label)
            ax.grid(True, axis="y", alpha=0.3)
        axes[0, 0].legend(loc="upper right", fontsize=8)
        axes[1, 0].set_xlabel("measurement")
    width = 0.26
    axis_colors = ("tab:red", "tab:green", "tab:blue")
    for row, (ax, scale, label) in enumerate(
        (
            (axes[0, -1], np.degrees(1.0), "1-sigma rotation (deg)"),
            (axes[1, -1], 1.0, f"1-sigma translation{ulabel}"),
        )
    ):
        s = std.reshape(len(names), 6)[:, 3 * row : 3 * row + 3] * scale
        finite = np.isfinite(s)
        top = float(s[finite].max()) * 1.15 if finite.any() and s[finite].max() > 0 else 1.0
        for a in range(3):
            x = np.arange(len(names)) + (a - 1) * width
            ax.bar(
                x, np.where(finite[:, a], s[:, a], 0.0), width, color=axis_colors[a], label="xyz"[a]
            )
            for k in np.flatnonzero(~finite[:, a]):
                ax.bar(x[k], top, width, color="lightgrey", hatch="//", edgecolor="k")
                ax.text(x[k], top, "undetermined", rotation=90, ha="center", va="top", fontsize=7)
        ax.set_xticks(np.arange(len(names)), names)
        ax.set_ylabel(label)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0, -1].legend(loc="upper right", fontsize=8, title="own axis", title_fontsize=8)
    fig.suptitle(title or f"{result.method}: {result.status}", fontsize=10)
    return save(fig, path)


def plot_sweep(sweeps, path, unit: str = "", title: str = "") -> str:
    """PNG of median rotation and translation error vs noise for each solver of a Monte-Carlo sweep
    (a :class:`jaxcal.study.Sweep` or ``{name: Sweep}``), with the band of the median predicted
    1-sigma (norm of the rotation / translation parts) where a solver reports one."""
    one = not isinstance(sweeps, Mapping)
    sweeps = {s.name or "solver": s for s in ([sweeps] if one else sweeps.values())}
    fig, axes = figure(1, 2, figsize=(10, 4))
    for name, s in sweeps.items():
        x = np.asarray(s.noise_levels)
        ok = s.ok()
        for ax, err, sl in (
            (axes[0], np.degrees(np.asarray(s.rotation_error)), slice(0, 3)),
            (axes[1], np.asarray(s.translation_error), slice(3, 6)),
        ):
            med = np.array(
                [np.median(err[i][ok[i]]) if ok[i].any() else np.nan for i in range(len(x))]
            )
            (line,) = ax.plot(x, med, marker="o", label=name)
            std = np.linalg.norm(np.asarray(s.std)[..., sl], axis=-1)
            if sl.start == 0:
                std = np.degrees(std)
            if np.isfinite(std).any():
                pred = np.array(
                    [np.nanmedian(std[i][ok[i]]) if ok[i].any() else np.nan for i in range(len(x))]
                )
                ax.fill_between(x, 0, pred, color=line.get_color(), alpha=0.15)
    axes[0].set(xlabel="noise level", ylabel="median rotation error (deg)")
    axes[1].set(xlabel="noise level", ylabel=f"median translation error{_unit_label(unit)}")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend()
    if title:
        fig.suptitle(title + "  (shaded: median predicted 1-sigma)")
    return save(fig, path)


def plot_kinematic_residuals(path, result, nominal, q, measurements, unit: str = "") -> str:
    """PNG: per-configuration position residual of the nominal model (with the identified base and
    tool frames) and of the calibrated one, on a log scale.

    Args:
        result: a :class:`jaxcal.kinematics.KinematicCalibration` of ``"pose"`` or ``"point"`` data.
        nominal: the nominal model it started from; ``q``: ``(N, n)`` configurations.
        measurements: ``(N, 4, 4)`` poses or ``(N, 3)`` points, as calibrated.
    """
    from .lie import se3

    F0 = nominal.forward(q)
    if result.kind == "pose":
        p_meas = np.asarray(measurements)[:, :3, 3]
        before = np.linalg.norm(
            np.asarray(result.base @ F0 @ result.tool)[:, :3, 3] - p_meas, axis=-1
        )
        after = np.linalg.norm(np.asarray(result.predict(q))[:, :3, 3] - p_meas, axis=-1)
    else:
        p_meas = np.asarray(measurements)
        before = np.linalg.norm(
            np.asarray(se3.apply(result.base @ F0, result.tool[:3, 3])) - p_meas, axis=-1
        )
        after = np.linalg.norm(np.asarray(result.predict(q)) - p_meas, axis=-1)
    fig, ax = figure(figsize=(8, 3.5))
    idx = np.arange(1, len(before) + 1)
    ax.bar(idx - 0.2, before, 0.4, label=f"nominal (rms {np.sqrt(np.mean(before**2)):.3g} {unit})")
    ax.bar(idx + 0.2, after, 0.4, label=f"calibrated (rms {np.sqrt(np.mean(after**2)):.3g} {unit})")
    ax.set_yscale("log")
    ax.set_xlabel("configuration")
    ax.set_ylabel(f"position residual{_unit_label(unit)}")
    ax.legend()
    return save(fig, path, dpi=120)
