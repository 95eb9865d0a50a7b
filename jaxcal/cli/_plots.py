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
