"""The reprojection plot of the image commands (``jaxcal calibrate camera`` and ``hand-eye
--images``)."""

from __future__ import annotations

import numpy as np


def plot_reprojection(
    path,
    names,
    per_image_rms_px,
    image,
    detected,
    reprojected,
    *,
    image_name: str = "",
    rms_px: float | None = None,
    corners=None,
    title: str = "",
) -> str:
    """PNG of a reprojection fit (camera or hand-eye from images): left, the RMS per image (px),
    images without a fitted value (``nan``: no or too few corners, not used) marked in grey; right,
    ``image`` with the ``detected`` (green +) and ``reprojected`` (red x) corners, ``(K, 2)`` pixels
    each.

    Drawn with :func:`jaxcal.plot.figure` (a ``Figure`` on an Agg canvas): the caller's pyplot
    backend is untouched.
    """
    from ..plot import figure, save

    per = np.asarray(per_image_rms_px, float)
    fig, (a, b) = figure(1, 2, figsize=(13, 4.8), width_ratios=[1, 1.1])
    idx = np.arange(len(names))
    used = np.isfinite(per)
    a.bar(idx[used], per[used], color="tab:blue")
    if (~used).any():
        top = float(per[used].max()) if used.any() else 1.0
        a.bar(
            idx[~used],
            np.full((~used).sum(), 0.04 * top),
            color="lightgrey",
            hatch="//",
            edgecolor="k",
            label="not used",
        )
        a.legend(loc="upper right", fontsize=8)
    labels = (
        list(names)
        if corners is None
        else [f"{n} ({int(c)})" for n, c in zip(names, corners, strict=False)]
    )
    a.set_xticks(idx, labels, rotation=60, fontsize=7)
    a.set_ylabel("reprojection RMS (px)")
    a.grid(True, axis="y", alpha=0.3)
    a.set_title(
        "per image"
        + ("" if corners is None else " (corners)")
        + ("" if rms_px is None else f"; all: {float(rms_px):.3f} px"),
        fontsize=10,
    )
    img = np.asarray(image)
    b.imshow(img if img.ndim == 2 else img[..., 2::-1], cmap="gray")
    det, rep = (
        np.asarray(detected, float).reshape(-1, 2),
        np.asarray(reprojected, float).reshape(-1, 2),
    )
    b.plot(det[:, 0], det[:, 1], "g+", ms=8, label="detected")
    b.plot(rep[:, 0], rep[:, 1], "rx", ms=6, label="reprojected")
    both = np.concatenate([det, rep])
    if len(both):  # zoom on the target, where the marks can be told apart
        lo, hi = both.min(0), both.max(0)
        pad = np.maximum(0.6 * (hi - lo).max(), 40.0)
        h, w = img.shape[:2]
        b.set_xlim(max(lo[0] - pad, -0.5), min(hi[0] + pad, w - 0.5))
        b.set_ylim(min(hi[1] + pad, h - 0.5), max(lo[1] - pad, -0.5))
    b.set_title(image_name, fontsize=10)
    b.legend(loc="lower right", fontsize=8)
    b.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    return save(fig, path)
