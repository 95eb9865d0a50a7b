"""PNG plots for the command line (matplotlib, headless)."""

from __future__ import annotations

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def hand_eye_pose_residuals(T_base_gripper, T_cam_target, X, setup: str = "eye_in_hand"):
    """Per-station residuals of a hand-eye solution: rotation angle (rad) and translation distance
    between each measured ``T_cam_target`` and the one predicted from ``X`` and the mean target pose
    ``Y`` (``G_i X C_i = Y``, ``G = T_base_gripper`` or its inverse for eye-to-hand)."""
    from ..lie import se3, so3

    G = np.asarray(T_base_gripper, float)
    if setup == "eye_to_hand":
        G = np.asarray(se3.inverse(G))
    C = np.asarray(T_cam_target, float)
    Yi = G @ np.asarray(X) @ C
    Y = np.asarray(se3.from_qt(so3.average(so3.from_matrix(Yi[:, :3, :3])), Yi[:, :3, 3].mean(0)))
    pred = np.asarray(se3.inverse(np.asarray(X))) @ np.asarray(se3.inverse(G)) @ Y
    ang, dist = se3.distance(pred, C)
    return np.asarray(ang), np.asarray(dist)


def plot_hand_eye_residuals(T_base_gripper, T_cam_target, result, path, setup="eye_in_hand", unit="", title=""):
    """Bar plots of the per-station rotation (deg) and translation residuals of ``result.X``."""
    ang, dist = hand_eye_pose_residuals(T_base_gripper, T_cam_target, result.X, setup)
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    idx = np.arange(len(ang))
    inl = np.asarray(result.inliers) if getattr(result, "inliers", None) is not None else np.ones(len(ang), bool)
    if inl.shape != ang.shape:
        inl = np.ones(len(ang), bool)
    colors = np.where(inl, "tab:blue", "tab:red")
    axes[0].bar(idx, np.degrees(ang), color=colors)
    axes[0].set_ylabel("rotation (deg)")
    axes[1].bar(idx, dist, color=colors)
    axes[1].set_ylabel(f"translation{' (' + unit + ')' if unit else ''}")
    axes[1].set_xlabel("station")
    fig.suptitle(title or f"hand-eye residuals per station ({result.method}; red: rejected)")
    for ax in axes:
        ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def _per_measurement(residuals, result):
    """``(angle_rad (N,), distance (N,))`` from an explicit ``residuals`` or ``result.residuals``, or
    ``None``. Accepts the pair or an ``(N, 6)`` tangent array ``[rotation (rad), translation]``."""
    if residuals is None:
        residuals = getattr(result, "residuals", None)
    if residuals is None:
        return None
    if isinstance(residuals, (tuple, list)) and len(residuals) == 2:
        ang, dist = (np.asarray(a, float).reshape(-1) for a in residuals)
        if ang.shape != dist.shape:
            raise ValueError(f"plot_calibration: {ang.size} rotation but {dist.size} translation residuals")
        return ang, dist
    r = np.asarray(residuals, float)
    if r.ndim != 2 or r.shape[1] != 6:
        raise ValueError(
            "plot_calibration: residuals must be (angles (N,), distances (N,)) or an (N, 6) array "
            f"[rotation (rad), translation], got shape {r.shape}"
        )
    return np.linalg.norm(r[:, :3], axis=1), np.linalg.norm(r[:, 3:], axis=1)


def plot_calibration(result, path, *, residuals=None, unit: str | None = None, title: str = "") -> str:
    """PNG of a hand-eye-family result (AX=XB, AX=YB or AXB=YCZ): what it determined and how well.

    Right column, always: the 1-sigma of every unknown (``X``, ``Y``, ``Z`` as solved), rotation in
    degrees and translation in the length unit, one bar per axis of the unknown's own frame
    (right-perturbation tangent, DESIGN.md); directions the data do not determine are marked
    "undetermined". Left column, when per-measurement residuals are known: rotation (deg) and
    translation residual per measurement, rejected ones (``result.inliers`` False) in red, the RMS
    dashed.

    Args:
        result: one (not batched) :class:`jaxcal.handeye.CalibrationResult`.
        path: PNG file to write.
        residuals: per-measurement residuals, ``(angle_rad (N,), distance (N,))`` or an ``(N, 6)`` array
            ``[rotation (rad), translation]``; default ``result.residuals`` where the result carries
            one, else only the 1-sigma are drawn.
        unit: length unit for the labels; default ``result.unit``.
        title: figure title; default names the method and status.

    Returns:
        ``str(path)``. Headless (matplotlib's Agg backend).
    """
    code = np.asarray(result.status_code)
    if code.ndim > 0:
        raise ValueError(f"plot_calibration: plots one problem; got a batch of {code.size} (index it first)")
    unit = result.unit if unit is None else unit
    ulabel = f" ({unit})" if unit else ""
    per = _per_measurement(residuals, result)
    names = [name for name, _ in result.unknowns()]
    std = np.asarray(result.std, float)
    if std.size != 6 * len(names):
        raise ValueError(f"plot_calibration: {std.size} standard deviations for unknowns {names}")
    plt = _pyplot()
    ncol = 2 if per is not None else 1
    fig, axes = plt.subplots(2, ncol, figsize=(5.5 * ncol + 1.5, 5.5), squeeze=False)
    if per is not None:
        ang, dist = per
        idx = np.arange(ang.size)
        inl = np.asarray(result.inliers) if getattr(result, "inliers", None) is not None else None
        if inl is None or inl.shape != ang.shape:
            inl = np.ones(ang.size, bool)
        colors = np.where(inl, "tab:blue", "tab:red")
        for ax, values, label in ((axes[0, 0], np.degrees(ang), "rotation residual (deg)"),
                                  (axes[1, 0], dist, f"translation residual{ulabel}")):
            ax.bar(idx, values, color=colors)
            ax.axhline(float(np.sqrt(np.mean(values[inl] ** 2))) if inl.any() else 0.0, color="k", ls="--", lw=1,
                       label="RMS")
            ax.set_ylabel(label)
            ax.grid(True, axis="y", alpha=0.3)
        axes[0, 0].legend(loc="upper right", fontsize=8)
        axes[1, 0].set_xlabel("measurement")
    width = 0.26
    axis_colors = ("tab:red", "tab:green", "tab:blue")
    for row, (ax, scale, label) in enumerate(((axes[0, -1], np.degrees(1.0), "1-sigma rotation (deg)"),
                                              (axes[1, -1], 1.0, f"1-sigma translation{ulabel}"))):
        s = std.reshape(len(names), 6)[:, 3 * row : 3 * row + 3] * scale
        finite = np.isfinite(s)
        top = float(s[finite].max()) * 1.15 if finite.any() and s[finite].max() > 0 else 1.0
        for a in range(3):
            x = np.arange(len(names)) + (a - 1) * width
            ax.bar(x, np.where(finite[:, a], s[:, a], 0.0), width, color=axis_colors[a], label="xyz"[a])
            for k in np.flatnonzero(~finite[:, a]):
                ax.bar(x[k], top, width, color="lightgrey", hatch="//", edgecolor="k")
                ax.text(x[k], top, "undetermined", rotation=90, ha="center", va="top", fontsize=7)
        ax.set_xticks(np.arange(len(names)), names)
        ax.set_ylabel(label)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0, -1].legend(loc="upper right", fontsize=8, title="own axis", title_fontsize=8)
    fig.suptitle(title or f"{result.method}: {result.status}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
