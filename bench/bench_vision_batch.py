"""Batched reprojection hand-eye: many simulated cells in one vmapped jaxcal call, against the
OpenCV pipeline in a Python loop and against ``scipy.optimize.least_squares`` on the same residual.

Cells: :func:`jaxcal.vision.hand_eye_cell` (corner-only simulator, no rendering), eye-in-hand, the
shipped 7x5 ChArUco board (24 corners, those outside the 1600x1200 image masked), 0.3 px Gaussian
pixel noise, ``--stations`` robot stations per cell (default 20).

- OpenCV: per cell, ``cv2.solvePnP`` (iterative) on every image, then ``cv2.calibrateHandEye``
(PARK),
  all in a Python loop; timed over every cell.
- jaxcal: ``jax.jit(jax.vmap(vision.reprojection_hand_eye))`` over all cells in one call: per-image
  PnP start (homography), pose-based ``hand_eye(method="lm")``, then maximum likelihood over every
  corner on the ``jaxcal.least_squares`` driver, covariance included. Timed on its second call
  (the first, compilation included, is printed too).
- scipy: ``least_squares(method="lm")`` on the same reprojection residual written in numpy (X and
the
  target pose Y as rotation vector + translation increments, Jacobian by finite differences),
  started from the OpenCV pipeline's X (and the Y it implies), on the first ``--scipy-cells`` cells;
  timed per cell (the solve only: the start is the OpenCV row's work). Its X is also compared with
  jaxcal's (the same optimum up to the tolerances).

Errors of X against the truth: medians over the cells each method ran on. Ratios are of per-cell
times measured in this run.

Run: ``.venv/bin/python -m bench.bench_vision_batch [--cells 1000] [--stations 20] [--scipy-cells
100]``
"""

from __future__ import annotations

import argparse
import sys
import time

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import least_squares as scipy_least_squares

from jaxcal import vision
from jaxcal.lie import se3
from jaxcal.vision._handeye import target_pose

TGT = vision.charuco(7, 5, 0.036195, 0.018256, "DICT_6X6_250")
PTS = np.asarray(TGT.points)


def _mat(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.ravel(t)
    return T


def _rodrigues(w):
    th = np.linalg.norm(w)
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * (K @ K)


def _increment(T0, v):
    return T0 @ _mat(_rodrigues(v[:3]), v[3:])


def _inv(T):
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros_like(T)
    out[..., :3, :3] = np.swapaxes(R, -1, -2)
    out[..., :3, 3] = -np.einsum("...ji,...j->...i", R, t)
    out[..., 3, 3] = 1.0
    return out


def numpy_residual(v, X0, Y0, Ginv, pixels, maskf, params):
    """The reprojection residual of :func:`jaxcal.vision.reprojection_hand_eye` in numpy:
    ``project(inv(X) inv(G_i) Y, points) - pixels`` at the observed corners (zeros elsewhere)."""
    X, Y = _increment(X0, v[:6]), _increment(Y0, v[6:])
    C = _inv(X)[None] @ Ginv @ Y[None]
    p = np.einsum("nij,pj->npi", C[:, :3, :3], PTS) + C[:, None, :3, 3]
    x, y = p[..., 0] / p[..., 2], p[..., 1] / p[..., 2]
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = params
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    r = np.stack([fx * xd + cx, fy * yd + cy], -1) - pixels
    return (r * maskf[..., None]).ravel()


def opencv_cell(T, px, m, K, d):
    C = []
    for i in range(len(T)):
        _, rv, tv = cv2.solvePnP(PTS[m[i]], px[i][m[i]], K, d)
        C.append(_mat(cv2.Rodrigues(rv)[0], tv))
    C = np.stack(C)
    R, t = cv2.calibrateHandEye(
        list(T[:, :3, :3]),
        list(T[:, :3, 3:]),
        list(C[:, :3, :3]),
        list(C[:, :3, 3:]),
        method=cv2.CALIB_HAND_EYE_PARK,
    )
    return _mat(R, t), C


def run(cells: int = 1000, stations: int = 20, scipy_cells: int = 100, seed: int = 0) -> dict:
    cam = vision.default_camera()
    prob = vision.hand_eye_cell(jax.random.PRNGKey(seed), stations, noise_px=0.3, shape=(cells,))
    T, px, m = (np.asarray(a) for a in (prob.T_base_gripper, prob.pixels, prob.mask))
    K, d = np.asarray(cam.K), np.asarray(cam.dist)
    params = np.asarray(cam.params)
    scipy_cells = min(scipy_cells, cells)

    t0 = time.perf_counter()
    X_cv, C_cv = np.zeros((cells, 4, 4)), np.zeros((cells, stations, 4, 4))
    for b in range(cells):
        X_cv[b], C_cv[b] = opencv_cell(T[b], px[b], m[b], K, d)
    t_cv = (time.perf_counter() - t0) / cells

    f = jax.jit(jax.vmap(lambda T, px, m: vision.reprojection_hand_eye(T, px, m, PTS, cam)))
    t0 = time.perf_counter()
    r = jax.block_until_ready(f(T, px, m))
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    r = jax.block_until_ready(f(T, px, m))
    t_jc = (time.perf_counter() - t0) / cells
    ok = np.asarray(r.status_code) == 0

    starts = [
        (
            X_cv[b],
            np.asarray(target_pose(X_cv[b], T[b], C_cv[b])),
            _inv(T[b]),
            px[b],
            m[b].astype(float),
        )
        for b in range(scipy_cells)
    ]
    t0 = time.perf_counter()
    X_sp, nfev = [], []
    for a in starts:
        calls = [0]

        def fun(v, a=a, calls=calls):
            calls[0] += 1
            return numpy_residual(v, *a, params)

        sol = scipy_least_squares(fun, np.zeros(12), method="lm")
        X_sp.append(_increment(a[0], sol.x[:6]))
        nfev.append(calls[0])
    t_sp = (time.perf_counter() - t0) / max(scipy_cells, 1)
    X_sp = np.stack(X_sp)

    def err(Xh, idx=slice(None)):
        dR, dt = se3.distance(jnp.asarray(Xh), prob.X[idx])
        return float(np.median(np.degrees(np.asarray(dR)))), float(np.median(1000 * np.asarray(dt)))

    dR, dt = se3.distance(jnp.asarray(X_sp), r.X[:scipy_cells])
    return {
        "cells": cells,
        "stations": stations,
        "scipy_cells": scipy_cells,
        "corners": int(m.sum()),
        "t_cv": t_cv,
        "t_jc": t_jc,
        "t_first": t_first,
        "t_sp": t_sp,
        "ok": int(ok.sum()),
        "err_cv": err(X_cv),
        "err_jc": err(r.X),
        "err_sp": err(X_sp, slice(0, scipy_cells)),
        "err_jc_sub": err(r.X[:scipy_cells], slice(0, scipy_cells)),
        "err_cv_sub": err(X_cv[:scipy_cells], slice(0, scipy_cells)),
        "sp_vs_jc": (
            float(np.degrees(np.max(np.asarray(dR)))),
            float(1000 * np.max(np.asarray(dt))),
        ),
        "nfev": float(np.median(nfev)),
    }


def report(s: dict) -> str:
    n, ns = s["cells"], s["scipy_cells"]
    lines = [
        f"{n} simulated eye-in-hand cells x {s['stations']} stations, 0.3 px noise, "
        f"{s['corners'] / (n * s['stations']):.1f} "
        f"corners per image (24-corner ChArUco, 1600x1200); jaxcal status ok: {s['ok']}/{n}",
        "",
        "| method | per cell (ms) | jaxcal faster by | median X rotation error (deg) | "
        "median X translation error (mm) |",
        "|---|---|---|---|---|",
        f"| OpenCV `solvePnP` + `calibrateHandEye` PARK (Python loop, {n} cells) | "
        f"{1e3 * s['t_cv']:.3f} | "
        f"{s['t_cv'] / s['t_jc']:.1f}x | {s['err_cv'][0]:.4f} | {s['err_cv'][1]:.3f} |",
        f"| jaxcal `reprojection_hand_eye`, one vmapped call ({n} cells; first call "
        f"{s['t_first']:.1f} s) | "
        f"{1e3 * s['t_jc']:.3f} | 1x | {s['err_jc'][0]:.4f} | {s['err_jc'][1]:.3f} |",
        f"| scipy `least_squares` lm, numpy residual, from OpenCV's X ({ns} cells, solve only) | "
        f"{1e3 * s['t_sp']:.3f} | {s['t_sp'] / s['t_jc']:.1f}x | {s['err_sp'][0]:.4f} | "
        f"{s['err_sp'][1]:.3f} |",
        "",
        f"On the {ns} scipy cells: OpenCV {s['err_cv_sub'][0]:.4f} deg / "
        f"{s['err_cv_sub'][1]:.3f} mm, jaxcal "
        f"{s['err_jc_sub'][0]:.4f} deg / {s['err_jc_sub'][1]:.3f} mm (medians); scipy vs "
        f"jaxcal X at most "
        f"{s['sp_vs_jc'][0]:.2e} deg / {s['sp_vs_jc'][1]:.2e} mm apart; scipy median "
        f"{s['nfev']:.0f} residual "
        "evaluations per cell (finite-difference Jacobian included).",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cells", type=int, default=1000)
    ap.add_argument("--stations", type=int, default=20)
    ap.add_argument("--scipy-cells", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(
        [] if argv is None else argv
    )  # `jaxcal bench` calls main() under its own argv
    print(report(run(a.cells, a.stations, a.scipy_cells, a.seed)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
