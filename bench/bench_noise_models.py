"""Hand-eye accuracy on hard data (issue 14): anisotropic camera noise plus robot noise, jaxcal's
``hand_eye`` against its closed forms, cv2.calibrateHandEye's five methods and the Cramér–Rao bound.

Conditions (``--conditions``, default all; lengths in mm, ``--cells`` cells of ``--poses`` stations
each, simulated by ``jaxcal.study.hand_eye_cells``: camera 0.3-0.8 m from the target, stations
rotated up to 46 deg about the target about random axes):

- ``a``: eye-in-hand, camera noise anisotropic in the camera frame, ``T_cam_target <- (R Exp(e_r),
  t + e_t)`` with ``e_r ~ N(0, (0.05 deg)^2 I)`` and ``e_t ~ N(0, diag(0.3, 0.3, 0.9)^2)`` mm
  (depth sigma = 3x lateral along the optical axis ``z``), plus robot noise ``T_base_gripper <-
  T_base_gripper exp(xi)`` (right perturbation, gripper frame), ``xi ~ N(0, diag(0.0005 rad I,
  0.3 mm I)^2)``;
- ``b``: the same, eye-to-hand;
- ``c``: control, eye-in-hand, isotropic camera noise only (0.05 deg, 0.5 mm), the noise that
  ``hand_eye(method="lm")`` models: it should sit at the bound there.

Columns: median over cells of ``X``'s translation error (mm) and rotation error (deg); for the
jaxcal ``lm`` rows and the oracle, the ratio of that median to the best of the ten baselines (five
jaxcal closed forms, five cv2 methods); ``eff``: the efficiency ratio, the RMS of each cell's
right-tangent error whitened by that cell's own Cramér–Rao bound (``jaxcal.study.efficiency_ratio``:
1.0 at the bound); ``eff/dof``: RMS of ``e_k / sqrt(CRB_kk)`` per dof; ``cover``: the fraction of
cells with ``|e_k| <`` the result's reported 1-sigma, per dof (0.683 ideal). Reference rows (not
baselines): ``oracle GLS``, generalised least squares weighted by the true residual covariances of
both sensors (``jaxcal.study.crb_weighted_fit``, started at the default ``lm`` estimate): what an
estimator that knows the noise reaches; ``bound``: errors drawn from each cell's CRB.

``hand_eye`` rows: the default call; ``noise=`` known for the isotropic control; and, when
``hand_eye`` takes ``noise_model=``, one row per model (``--noise-models``) and rows with the true
camera covariance as ``noise=`` (and the robot sigmas as ``robot_noise=``, if it takes that;
``--no-known`` leaves them out); ``--row 'NAME={"kw": value}'`` adds any call (the strings
``"$camera_cov"``, ``"$robot_cov"`` stand for the simulated ``(6, 6)`` covariances,
``"$robot_sigmas"`` for the robot's ``(sigma_rot, sigma_trans)``). A row whose call raises prints
the error instead of numbers.

Run: ``.venv/bin/python -m bench.bench_noise_models [--cells 200] [--poses 25] [--conditions abc]``
"""

from __future__ import annotations

import argparse
import datetime
import inspect
import json
import os
import platform
import subprocess
import time
from dataclasses import dataclass

import cv2
import jax
import jax.numpy as jnp
import numpy as np

import jaxcal as jc
from jaxcal.lie import se3

CLOSED_FORMS = ("tsai", "park", "horaud", "andreff", "daniilidis")
CV = {
    "TSAI": cv2.CALIB_HAND_EYE_TSAI,
    "PARK": cv2.CALIB_HAND_EYE_PARK,
    "HORAUD": cv2.CALIB_HAND_EYE_HORAUD,
    "ANDREFF": cv2.CALIB_HAND_EYE_ANDREFF,
    "DANIILIDIS": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
FALLBACK_NOISE_MODELS = ("isotropic", "per_axis", "full", "robot", "auto")


@dataclass(frozen=True)
class Condition:
    """One simulated condition: setup, noise covariances ``[rot (rad), trans (mm)]`` and, where
    the camera noise is isotropic, the ``(sigma_rot, sigma_trans)`` that ``noise=`` can take."""

    name: str
    setup: str
    camera_cov: np.ndarray
    robot_cov: np.ndarray | None
    text: str
    known_noise: tuple[float, float] | None = None


def conditions() -> dict[str, Condition]:
    """The three conditions of the module docstring."""
    aniso = np.asarray(jc.study.camera_noise_covariance(np.radians(0.05), 0.3, 3.0))
    robot = np.asarray(jc.study.robot_noise_covariance(0.0005, 0.3))
    iso = np.diag([np.radians(0.05) ** 2] * 3 + [0.5**2] * 3)
    cam_text = "camera 0.05 deg, 0.3 mm lateral / 0.9 mm depth (camera frame)"
    rob_text = "robot 0.0005 rad, 0.3 mm (gripper frame)"
    return {
        "a": Condition("a", "eye_in_hand", aniso, robot, f"eye-in-hand, {cam_text} + {rob_text}"),
        "b": Condition("b", "eye_to_hand", aniso, robot, f"eye-to-hand, {cam_text} + {rob_text}"),
        "c": Condition(
            "c",
            "eye_in_hand",
            iso,
            None,
            "control: eye-in-hand, isotropic camera noise only 0.05 deg / 0.5 mm",
            (float(np.radians(0.05)), 0.5),
        ),
    }


@dataclass
class Row:
    """Errors of one method over the cells: ``X`` ``(M, 4, 4)``, ``std`` ``(M, 6)`` or None."""

    name: str
    X: np.ndarray | None
    std: np.ndarray | None = None
    seconds: float = 0.0
    baseline: bool = False
    error: str = ""


def cv2_hand_eye(T_base_gripper: np.ndarray, T_cam_target: np.ndarray, method: int, setup: str):
    """``X`` ``(4, 4)`` from cv2.calibrateHandEye (OpenCV's gripper2base = ``T_base_gripper``,
    target2cam = ``T_cam_target``; eye-to-hand passes base2gripper, the inverse, and gets
    ``T_base_cam``, as tests/opencv_protocol.py does)."""
    G = np.asarray(T_base_gripper)
    if setup == "eye_to_hand":  # closed-form inverse [R^T, -R^T t]
        Rt = np.swapaxes(G[:, :3, :3], -1, -2)
        G = np.concatenate([Rt, -Rt @ G[:, :3, 3:4]], -1)
    R, t = cv2.calibrateHandEye(
        list(G[:, :3, :3]),
        list(G[:, :3, 3:4]),
        list(T_cam_target[:, :3, :3]),
        list(T_cam_target[:, :3, 3:4]),
        method=method,
    )
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, np.ravel(t)
    return X


def _jaxcal_row(name, cells, baseline=False, **kwargs) -> Row:
    t0 = time.perf_counter()
    try:
        r = jc.hand_eye(cells.T_base_gripper, cells.T_cam_target, setup=cells.setup, **kwargs)
        X = np.asarray(r.X)
        cov = getattr(r, "covariance", None)
        std = None
        if cov is not None:
            std = np.sqrt(np.diagonal(np.asarray(cov), axis1=-2, axis2=-1)[..., :6])
            if not np.isfinite(std).any():
                std = None
        X = np.where((np.asarray(r.status_code) == 0)[..., None, None], X, np.nan)
    except (ValueError, TypeError) as exc:
        return Row(name, None, error=f"{type(exc).__name__}: {exc}"[:120])
    return Row(name, X, std, time.perf_counter() - t0, baseline)


def _noise_models(option: str) -> list[str]:
    """``noise_model=`` values to run: none when ``hand_eye`` has no such argument."""
    if "noise_model" not in inspect.signature(jc.hand_eye).parameters or option == "none":
        return []
    if option != "auto":
        return [m for m in option.split(",") if m]
    import jaxcal.handeye as he

    for mod in [he, *(getattr(he, n) for n in dir(he) if n.startswith("_axxb"))]:
        found = getattr(mod, "NOISE_MODELS", None)
        if found:
            return list(found)
    return list(FALLBACK_NOISE_MODELS)


def _expand(value, cond: Condition):
    if value == "$camera_cov":
        return jnp.asarray(cond.camera_cov)
    if value == "$robot_cov":
        return None if cond.robot_cov is None else jnp.asarray(cond.robot_cov)
    if value == "$robot_sigmas":
        return None if cond.robot_cov is None else _robot_sigmas(cond)
    return value


def _robot_sigmas(cond: Condition) -> tuple[float, float]:
    """``(sigma_rot, sigma_trans)`` of the condition's isotropic robot noise."""
    d = np.sqrt(np.diag(cond.robot_cov))
    return float(d[0]), float(d[3])


def run_condition(cond: Condition, args, key) -> tuple[list[Row], object, object]:
    """Simulate the cells of one condition, solve them every way, return ``(rows, cells, crb)``."""
    cells = jc.study.hand_eye_cells(
        key,
        args.cells,
        setup=cond.setup,
        n_poses=args.poses,
        camera_cov=cond.camera_cov,
        robot_cov=np.zeros((6, 6)) if cond.robot_cov is None else cond.robot_cov,
    )
    crb = jc.study.cells_crb(cells)
    rows = [_jaxcal_row("jaxcal lm (default)", cells)]
    if cond.known_noise is not None:
        rows.append(_jaxcal_row("jaxcal lm noise=known", cells, noise=cond.known_noise))
    for m in _noise_models(args.noise_models):
        rows.append(_jaxcal_row(f"jaxcal lm noise_model={m}", cells, noise_model=m))
    params = inspect.signature(jc.hand_eye).parameters
    if args.known and "noise_model" in params and cond.known_noise is None:
        # The noise-model API takes a known (6, 6) camera covariance and robot sigmas.
        cam = jnp.asarray(cond.camera_cov)
        rows.append(_jaxcal_row("jaxcal lm noise=true cam cov", cells, noise=cam))
        if "robot_noise" in params and cond.robot_cov is not None:
            rows.append(
                _jaxcal_row(
                    "jaxcal lm noise=cov+robot_noise",
                    cells,
                    noise=cam,
                    robot_noise=_robot_sigmas(cond),
                )
            )
    for spec in args.row:
        name, _, kw = spec.partition("=")
        kwargs = {k: _expand(v, cond) for k, v in json.loads(kw or "{}").items()}
        rows.append(_jaxcal_row(f"jaxcal {name}", cells, **kwargs))
    for m in CLOSED_FORMS:
        rows.append(_jaxcal_row(f"jaxcal {m}", cells, baseline=True, method=m))
    G, C = np.asarray(cells.T_base_gripper), np.asarray(cells.T_cam_target)
    for name, flag in CV.items():
        t0 = time.perf_counter()
        X = np.stack([cv2_hand_eye(G[i], C[i], flag, cond.setup) for i in range(G.shape[0])])
        rows.append(Row(f"cv2 {name}", X, None, time.perf_counter() - t0, True))
    if not args.no_oracle:
        t0 = time.perf_counter()
        X0 = rows[0].X if rows[0].X is not None else np.asarray(cells.X)
        X0 = np.where(np.isfinite(X0), X0, np.asarray(cells.X))  # a failed start: the truth
        Xo, _ = jc.study.cells_weighted_fit(cells, X0, crb)
        rows.append(
            Row("ref: oracle GLS (true S_i)", np.asarray(Xo), None, time.perf_counter() - t0)
        )
    return rows, cells, crb


def _bound_sample(crb, X_true, rng, draws: int = 64):
    """Median translation / rotation errors of estimates drawn from each cell's CRB, and the
    draws' efficiency ratio (1 by construction, up to sampling)."""
    P = np.asarray(crb.covariance)
    L = np.linalg.cholesky(P)
    z = rng.standard_normal((P.shape[0], draws, 6))
    e = np.einsum("mij,mdj->mdi", L, z)
    X_hat = np.asarray(X_true)[:, None] @ np.asarray(se3.exp(e))
    ang, dist = se3.distance(np.asarray(X_true)[:, None], X_hat)
    return float(np.median(dist)), float(np.degrees(np.median(ang))), e, X_hat


def table(cond: Condition, rows: list[Row], cells, crb, args) -> str:
    """The condition's table (see the module docstring for the columns)."""
    X_true = np.asarray(cells.X)
    stats = []
    for row in rows:
        if row.X is None:
            stats.append(None)
            continue
        e = np.asarray(jc.study.tangent_errors(row.X, X_true))
        ang, dist = (np.asarray(a) for a in se3.distance(X_true, row.X))
        ang, dist = (
            np.where(np.isfinite(ang), ang, np.inf),
            np.where(np.isfinite(dist), dist, np.inf),
        )
        eff, per = jc.study.efficiency_ratio(np.where(np.isfinite(e), e, np.inf), crb.covariance)
        cover = None if row.std is None else jc.study.coverage_per_dof(e, row.std)
        fails = int((~np.isfinite(dist)).sum())
        stats.append(
            (float(np.median(dist)), float(np.degrees(np.median(ang))), eff, per, cover, fails)
        )
    base = [s for s, r in zip(stats, rows, strict=True) if r.baseline and s is not None]
    best_t = min(s[0] for s in base) if base else np.nan
    best_r = min(s[1] for s in base) if base else np.nan
    best_t_name = next(
        r.name for s, r in zip(stats, rows, strict=True) if s and r.baseline and s[0] == best_t
    )
    best_r_name = next(
        r.name for s, r in zip(stats, rows, strict=True) if s and r.baseline and s[1] == best_r
    )
    dofs = "   rx   ry   rz   tx   ty   tz"
    head = (
        f"{'method':34s} {'t med mm':>9s} {'R med deg':>9s} {'t/best':>6s} {'R/best':>6s} "
        f"{'eff':>6s} |eff/dof{dofs} |cover  {dofs} | fail  s(+compile)"
    )
    lines = [
        f"({cond.name}) {cond.text}; {args.cells} cells x {args.poses} stations",
        head,
        "-" * len(head),
    ]
    for row, s in zip(rows, stats, strict=True):
        if s is None:
            lines.append(f"{row.name:34s} {row.error}")
            continue
        t, r, eff, per, cover, fails = s
        ratio = " " * 13 if row.baseline else f"{t / best_t:6.3f} {r / best_r:6.3f}"
        per_s = " ".join(f"{v:4.2f}" if v < 10 else f"{v:4.1f}" for v in per)
        cov_s = " ".join(f"{v:4.2f}" for v in cover) if cover is not None else " " * 29
        lines.append(
            f"{row.name:34s} {t:9.4f} {r:9.5f} {ratio} {eff:6.3f} |       {per_s} |       "
            f"{cov_s} | {fails:4d} {row.seconds:5.1f}"
        )
    bt, br, e, _ = _bound_sample(crb, X_true, np.random.default_rng(args.seed))
    lines.append(f"{'ref: bound (draws from CRB)':34s} {bt:9.4f} {br:9.5f}")
    lines.append(
        f"best baseline: translation {best_t_name} {best_t:.4f} mm, rotation {best_r_name} "
        f"{best_r:.5f} deg; CRB sqrt-diag median over cells: "
        + " ".join(
            f"{v:.3g}"
            for v in np.median(np.asarray(crb.std), 0) * np.r_[[180 / np.pi] * 3, [1] * 3]
        )
        + " (deg, mm)"
    )
    return "\n".join(lines)


def machine() -> str:
    """One line: host, CPU, cores, load, versions, date and commit."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
        ).stdout.strip()
    except OSError:
        commit = "?"
    load = " ".join(f"{v:.1f}" for v in os.getloadavg())
    return (
        f"{datetime.datetime.now().isoformat(timespec='seconds')}  {platform.node()}  {cpu}, "
        f"{os.cpu_count()} cores (load {load}); jax {jax.__version__} on "
        f"{jax.devices()[0].platform}, cv2 {cv2.__version__}, jaxcal commit {commit or '?'}"
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cells", type=int, default=200, help="cells per condition")
    p.add_argument("--poses", type=int, default=25, help="stations per cell")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--conditions", default="abc", help="letters of the conditions to run")
    p.add_argument(
        "--noise-models",
        default="auto",
        help="comma list of hand_eye noise_model= values, 'auto' (those jaxcal lists) or 'none'",
    )
    p.add_argument("--row", action="append", default=[], help="NAME=JSON kwargs of hand_eye")
    p.add_argument("--no-oracle", action="store_true", help="skip the oracle GLS reference")
    p.add_argument(
        "--no-known",
        dest="known",
        action="store_false",
        help="skip the rows with the true noise given (where hand_eye takes noise_model=)",
    )
    args = p.parse_args(argv)
    print(machine(), flush=True)
    t_all = time.perf_counter()
    conds = conditions()
    key = jax.random.PRNGKey(args.seed)
    for letter in args.conditions:
        cond = conds[letter]
        rows, cells, crb = run_condition(cond, args, jax.random.fold_in(key, ord(letter)))
        print("\n" + table(cond, rows, cells, crb, args), flush=True)
    print(f"\ntotal {time.perf_counter() - t_all:.0f} s (compile included)")


if __name__ == "__main__":
    main()
