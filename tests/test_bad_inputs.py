"""Bad-input corpus: every public entry point x the inputs real users feed it (issue 13).

Each (entry point, input) pair must end in one of
- ``ok``: a result whose status is "ok" and whose every floating-point value is finite;
- ``flagged``: a result returned with a non-ok status (rank deficient, not converged), never
  silently "ok";
- ``error``: ``ValueError``/``TypeError`` whose message names the argument (or file) at fault, or
for
  defects of the data as a whole (no motion, one rotation axis) the entry point;
never another exception type, never "ok" with a non-finite value. Cases marked ``must="ok"`` are
real inputs that have to calibrate (rounded prints, float32, nested lists); ``must="error"`` are
defects that have to be refused.

Poses are noise-free consistent scenes built here in numpy (independent of jaxcal.sim). N is fixed
per entry point (8 poses, 12 where the method needs more) so that every case that reaches a solver
reuses one compiled program; the CLI runs in-process on files of the same shapes.
"""

from __future__ import annotations

import collections
import json

import numpy as np
import pytest

import jaxcal as jc
from jaxcal.cli import main as cli_main

N = 8
# calibrate_laser needs >= 10 readings, solve_axbycz's Kronecker start >= 10 measurements
N_BIG = 12
OUTCOMES: collections.Counter = collections.Counter()
FLAGGED: list[str] = []  # results returned with a non-ok status, for the report

# (entry point, case) pairs the hand-eye solvers (lead's code) do not meet yet: xfail(strict), so a
# fix shows up as XPASS and the mark is then removed. Empty: the whole corpus passes.
KNOWN_FAILING: dict[tuple[str, str], str] = {}

# Compile budget: each solver program costs 10-50 s to compile on 2 cores (cold cache). In the
# normal suite hand_eye, pivot_calibration and the line/plane/sphere fits run every case (the CLI
# reuses their programs); for the other entry points only the cases refused at the Python boundary
# run there, and the cases that reach the solver are `slow` (make test-slow).
SOLVER_CASES = (
    "N=2",
    "identical poses",
    "nested lists",
    "float32",
    "rounded to 6 decimals",
    "1e9-scale translations",
    "integers",
    "pure translations",
    "single-axis rotations",
    "1e9 offset",
)
SLOW_ENTRIES = (
    "solve_axxb",
    "solve_axyb",
    "robot_world_hand_eye",
    "solve_axbycz",
    "calibrate_laser",
    "fit_cylinder",
    "fit_cube_corner",
    "groove_frame",
)


# ----------------------------------------------------------------------------------- numpy scenes
def _rot(v) -> np.ndarray:
    """Rodrigues' formula (numpy, independent of jaxcal.lie)."""
    v = np.asarray(v, float)
    th = np.linalg.norm(v)
    if th < 1e-15:
        return np.eye(3)
    k = v / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def _pose(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _inv(T):
    return np.linalg.inv(T)


def _rotations(kind: str, n: int, rng) -> np.ndarray:
    if kind == "generic":
        return np.stack([_rot(rng.normal(size=3) * 0.6) for _ in range(n)])
    if kind == "pure translations":
        return np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    if kind == "single-axis rotations":
        return np.stack([_rot([0.0, 0.0, a]) for a in np.linspace(-1.0, 1.0, n)])
    if kind == "integers":  # 90-degree rotations about the three axes: integer matrices
        axes = [(np.pi / 2, 0, 0), (0, np.pi / 2, 0), (0, 0, np.pi / 2), (0, 0, -np.pi / 2)]
        R = [np.eye(3)]
        for i in range(n - 1):
            R.append(np.rint(R[-1] @ _rot(axes[i % len(axes)])))
        return np.stack(R)
    raise ValueError(kind)


def _translations(kind: str, n: int, rng) -> np.ndarray:
    t = rng.uniform(-300.0, 300.0, size=(n, 3)) + np.array([0.0, 0.0, 500.0])
    return np.rint(t) if kind == "integers" else t


X_TRUE = _pose(_rot([0.3, -0.2, 1.1]), [40.0, -20.0, 80.0])
Y_TRUE = _pose(_rot([-0.4, 0.9, 0.2]), [900.0, 150.0, -40.0])
Z_TRUE = _pose(_rot([0.7, 0.1, -0.5]), [-30.0, 60.0, 25.0])
INT_X = _pose(np.rint(_rot([0, 0, np.pi / 2])), [40.0, -20.0, 80.0])
INT_Y = _pose(np.rint(_rot([np.pi / 2, 0, 0])), [900.0, 150.0, -40.0])


def _robot(kind: str, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack(
        [
            _pose(R, t)
            for R, t in zip(_rotations(kind, n, rng), _translations(kind, n, rng), strict=False)
        ]
    )


def _hand_eye_scene(kind: str, n: int = N):
    """Eye-in-hand: ``T_cam_target_i = X^-1 G_i^-1 Y`` (Y = T_base_target, also T_base_world)."""
    X, Y = (INT_X, INT_Y) if kind == "integers" else (X_TRUE, Y_TRUE)
    G = _robot(kind, n)
    return G, _inv(X) @ _inv(G) @ Y


def _scene(entry: str, kind: str) -> dict[str, np.ndarray]:
    """Arguments of ``entry`` (name -> array) for one scene kind, with 1e-3 (length unit) of
    measurement noise on the last pose argument's translations, as real data have (integer scenes
    stay exact)."""
    args = _exact_scene(entry, kind)
    if kind != "integers":
        rng = np.random.default_rng(11)
        k = (
            "distances"
            if entry == "calibrate_laser"
            else [n for n in args if np.ndim(args[n]) == 3][-1]
        )
        v = np.array(args[k], dtype=float)
        if v.ndim == 3:
            v[:, :3, 3] += 1e-3 * rng.normal(size=v[:, :3, 3].shape)
        else:
            v += 1e-3 * rng.normal(size=v.shape)
        args[k] = v
    return args


def _exact_scene(entry: str, kind: str) -> dict[str, np.ndarray]:
    if entry in ("hand_eye", "robot_world_hand_eye"):
        G, C = _hand_eye_scene(kind)
        return {"T_base_gripper": G, ("T_cam_target" if entry == "hand_eye" else "T_cam_world"): C}
    if entry == "solve_axxb":
        G, C = _hand_eye_scene(kind, N + 1)
        return {"A": _inv(G[:-1]) @ G[1:], "B": C[:-1] @ _inv(C[1:])}
    if entry == "solve_axyb":
        G, C = _hand_eye_scene(kind)
        return {"A": G, "B": _inv(C)}  # G X = Y C^-1
    if entry == "solve_axbycz":
        X, Y, Z = (INT_X, INT_Y, INT_X) if kind == "integers" else (X_TRUE, Y_TRUE, Z_TRUE)
        A = _robot(kind, N_BIG, seed=1)
        B = _robot(kind, N_BIG, seed=2)
        return {"A": A, "B": B, "C": _inv(Y) @ A @ X @ B @ _inv(Z)}
    if entry == "pivot_calibration":
        R = _rotations(kind, N, np.random.default_rng(3))
        tip, pivot = np.array([4.0, -3.0, 140.0]), np.array([20.0, 30.0, -900.0])
        return {"T_cam_marker": np.stack([_pose(r, pivot - r @ tip) for r in R])}
    if entry == "calibrate_laser":
        rng = np.random.default_rng(4)
        if kind == "generic":
            R = np.stack(
                [_rot(np.r_[rng.uniform(-0.3, 0.3, 2), rng.uniform(-1, 1)]) for _ in range(N_BIG)]
            )
        elif kind == "integers":
            R = np.stack([np.rint(_rot([0, 0, k * np.pi / 2])) for k in range(N_BIG)])
        else:
            R = _rotations(kind, N_BIG, rng)
        t = rng.uniform(-80, 80, size=(N_BIG, 3)) * np.array([1, 1, 0.3]) + np.array([0, 0, 100.0])
        t = np.rint(t) if kind == "integers" else t
        T = np.stack([_pose(r, tt) for r, tt in zip(R, t, strict=True)])
        o, u = (
            np.array([10.0, -5.0, 60.0]),
            np.array([0.05, -0.03, 1.0]) / np.linalg.norm([0.05, -0.03, 1.0]),
        )
        n_pl, h = (
            np.array([0.0, 0.0, 1.0]),
            300.0,
        )  # the plane z = 300 in the base frame, facing the beam
        p0 = np.einsum("nij,j->ni", R, o) + t
        d = (h - p0 @ n_pl) / (np.einsum("nij,j->ni", R, u) @ n_pl)
        return {"T_base_flange": T, "distances": d}
    raise KeyError(entry)


POSE_ENTRIES = {
    "hand_eye": lambda a: jc.hand_eye(a["T_base_gripper"], a["T_cam_target"]),
    "solve_axxb": lambda a: jc.solve_axxb(a["A"], a["B"]),
    "solve_axyb": lambda a: jc.solve_axyb(a["A"], a["B"]),
    "robot_world_hand_eye": lambda a: jc.robot_world_hand_eye(
        a["T_base_gripper"], a["T_cam_world"]
    ),
    "solve_axbycz": lambda a: jc.solve_axbycz(a["A"], a["B"], a["C"]),
    "pivot_calibration": lambda a: jc.pivot_calibration(a["T_cam_marker"]),
    "calibrate_laser": lambda a: jc.calibrate_laser(a["T_base_flange"], a["distances"]),
}
HAND_EYE_FAMILY = ("hand_eye", "solve_axxb", "solve_axyb", "robot_world_hand_eye", "solve_axbycz")


# ------------------------------------------------------------------------------ pose input cases
def _first_pose(args) -> str:
    return next(k for k, v in args.items() if np.ndim(v) >= 3)


def _edit_first(fn):
    def case(args):
        args = dict(args)
        k = _first_pose(args)
        args[k] = fn(np.array(args[k], dtype=float))
        return args, k

    return case


def _set(idx, value):
    def fn(T):
        T[idx] = value
        return T

    return fn


def _reflect(T):
    T[1, :3, :3] = T[1, :3, :3] @ np.diag([1.0, 1.0, -1.0])
    return T


def _scale(T):
    T[1, :3, :3] *= 1.01
    return T


def _truncate(n):
    def case(args):
        return {k: np.asarray(v)[:n] for k, v in args.items()}, None

    return case


def _all(fn):
    def case(args):
        return {k: fn(np.asarray(v)) for k, v in args.items()}, None

    return case


def _identical(args):
    return {
        k: np.broadcast_to(np.asarray(v)[:1], np.shape(v)).copy() for k, v in args.items()
    }, None


def _scale_translations(args):
    out = {}
    for k, v in args.items():
        v = np.array(v, dtype=float)
        if v.ndim >= 3:
            v[..., :3, 3] *= 1e9
        else:
            v = v * 1e9  # laser distances scale with the scene
        out[k] = v
    return out, None


def _kind(kind):
    def case(entry):
        return _scene(entry, kind), None

    case.scene = True
    return case


# name -> (transformation, must): must is "ok", "error" or None (either outcome is acceptable).
POSE_CASES = {
    "NaN": (_edit_first(_set((2, 0, 3), np.nan)), "error"),
    "inf": (_edit_first(_set((3, 1, 1), np.inf)), "error"),
    "3x4": (_edit_first(lambda T: T[:, :3, :]), "error"),
    "16-vectors": (_edit_first(lambda T: T.reshape(len(T), 16)), "error"),
    "mismatched N": (_edit_first(lambda T: T[:-1]), "error"),
    "N=0": (_truncate(0), "error"),
    "N=1": (_truncate(1), "error"),
    "N=2": (_truncate(2), None),  # two AX=XB motions with distinct axes do determine X
    "identical poses": (_identical, "error"),
    "reflection (det -1)": (_edit_first(_reflect), "error"),
    "scaled rotation": (_edit_first(_scale), "error"),
    "bad bottom row": (_edit_first(_set((1, 3), [0.0, 0.0, 0.5, 1.0])), "error"),
    "string": (_edit_first(lambda T: "poses.csv"), "error"),
    "nested lists": (_all(lambda v: v.tolist()), "ok"),
    "float32": (_all(lambda v: v.astype(np.float32)), "ok"),
    "rounded to 6 decimals": (_all(lambda v: np.round(v, 6)), "ok"),
    "1e9-scale translations": (_scale_translations, None),
    "integers": (_kind("integers"), None),
    "pure translations": (_kind("pure translations"), None),
    "single-axis rotations": (_kind("single-axis rotations"), None),
}


# ----------------------------------------------------------------------------- point-fit scenes
def _points_scene(entry: str) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(5)
    s = np.linspace(-20.0, 20.0, N)
    wob = 0.01 * rng.normal(size=(N, 3))
    if entry == "fit_line":
        return {"points": np.outer(s, [0.6, 0.0, 0.8]) + [1.0, 2.0, 3.0] + wob}
    if entry == "fit_plane":
        uv = rng.uniform(-20, 20, size=(N, 2))
        return {"points": np.c_[uv, 0.1 * uv[:, 0] + 5.0] + wob}
    if entry == "fit_sphere":
        d = rng.normal(size=(N, 3))
        return {"points": 25.0 * d / np.linalg.norm(d, axis=1, keepdims=True) + [3.0, -2.0, 40.0]}
    if entry == "fit_cylinder":
        a = rng.uniform(0, 2 * np.pi, N_BIG)
        return {
            "points": np.c_[10.0 * np.cos(a), 10.0 * np.sin(a), rng.uniform(-30, 30, N_BIG)]
            @ _rot([0.2, 0.4, 0.0]).T
            + [5.0, 6.0, 7.0]
        }
    if entry == "fit_cube_corner":
        f = lambda i, j, k: np.stack([_ax(i, j, k, p) for p in rng.uniform(2, 20, (6, 2))])  # noqa: E731
        return {"points_a": f(0, 1, 2), "points_b": f(1, 2, 0), "points_c": f(2, 0, 1)}
    if entry == "groove_frame":
        T = _pose(_rot([0.4, -1.1, 2.0]), [40.0, -25.0, 950.0])
        g = np.linspace(5.0, 45.0, N)
        z = np.zeros(N)
        px = np.c_[g, z, z] @ T[:3, :3].T + T[:3, 3]
        py = np.c_[z, g, z] @ T[:3, :3].T + T[:3, 3]
        return {"points_x": px, "points_y": py, "origin": T[:3, 3].copy()}
    raise KeyError(entry)


def _ax(zero_axis, a1, a2, p):
    """A point on the cube face ``x[zero_axis] = 0`` at in-face coordinates ``p``."""
    v = np.zeros(3)
    v[a1], v[a2] = p
    return v


POINT_ENTRIES = {
    "fit_line": lambda a: jc.fit_line(a["points"]),
    "fit_plane": lambda a: jc.fit_plane(a["points"]),
    "fit_sphere": lambda a: jc.fit_sphere(a["points"]),
    "fit_cylinder": lambda a: jc.fit_cylinder(a["points"]),
    "fit_cube_corner": lambda a: jc.fit_cube_corner(a["points_a"], a["points_b"], a["points_c"]),
    "groove_frame": lambda a: jc.groove_frame(a["points_x"], a["points_y"], a["origin"]),
}


def _first_points(args) -> str:
    return next(iter(args))


def _edit_points(fn):
    def case(args):
        args = dict(args)
        k = _first_points(args)
        args[k] = fn(np.array(args[k], dtype=float))
        return args, k

    return case


def _truncate_points(n):
    def case(args):
        return {k: (np.asarray(v)[:n] if np.ndim(v) == 2 else v) for k, v in args.items()}, None

    return case


POINT_CASES = {
    "NaN": (_edit_points(_set((2, 1), np.nan)), "error"),
    "inf": (_edit_points(_set((3, 0), -np.inf)), "error"),
    "(N, 2) points": (_edit_points(lambda P: P[:, :2]), "error"),
    "(N, 4) points": (_edit_points(lambda P: np.c_[P, np.ones(len(P))]), "error"),
    "flat 3N vector": (_edit_points(lambda P: P.ravel()), "error"),
    "mismatched batch": (_edit_points(lambda P: np.stack([P, P])), "error"),
    "N=0": (_truncate_points(0), "error"),
    "N=1": (_truncate_points(1), "error"),
    "N=2": (_truncate_points(2), "error"),
    "identical points": (_edit_points(lambda P: np.broadcast_to(P[:1], P.shape).copy()), "error"),
    "string": (_edit_points(lambda P: "points.csv"), "error"),
    "nested lists": (_all(lambda v: v.tolist()), "ok"),
    "float32": (_all(lambda v: v.astype(np.float32)), "ok"),
    "integers": (_all(lambda v: np.rint(10.0 * v).astype(int)), None),
    "1e9 offset": (_all(lambda v: v + 1e9), None),
}
SINGLE_INPUT = ("fit_line", "fit_plane", "fit_sphere", "fit_cylinder")


# ------------------------------------------------------------------------------------ outcome
def _finite_leaves(result) -> list[np.ndarray]:
    import jax

    out = []
    for leaf in jax.tree_util.tree_leaves(result):
        a = np.asarray(leaf)
        if a.dtype.kind == "f":
            out.append(a)
    return out


def _judge(entry: str, call, names: tuple[str, ...], must: str | None) -> str:
    """Run ``call`` and classify it; fail on any other exception or a silent non-finite ok."""
    try:
        result = call()
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        assert any(n in msg for n in names), f"{entry}: message names none of {names}: {msg!r}"
        outcome = "error"
    else:
        status = str(result.status)
        if status == "ok":
            bad = [a for a in _finite_leaves(result) if not np.all(np.isfinite(a))]
            assert not bad, f"{entry}: status ok with non-finite values: {bad}"
            outcome = "ok"
        else:
            outcome = "flagged"
            FLAGGED.append(f"{entry}: {status}")
    OUTCOMES[outcome] += 1
    if must == "ok":
        assert outcome == "ok", f"{entry}: a real input must calibrate, got {outcome}"
    elif must == "error":
        assert outcome in ("error", "flagged"), f"{entry}: a defect must be refused, got {outcome}"
    return outcome


def _params(entries, cases):
    out = []
    for e in entries:
        for c in cases:
            if (e in SINGLE_INPUT and c == "mismatched batch") or (
                e == "pivot_calibration" and c == "mismatched N"
            ):
                continue  # one input: nothing to mismatch
            marks = ()
            if (e, c) in KNOWN_FAILING:
                marks = (pytest.mark.xfail(reason=KNOWN_FAILING[(e, c)], strict=True),)
            if e in SLOW_ENTRIES and c in SOLVER_CASES:
                marks = (*marks, pytest.mark.slow)
            out.append(pytest.param(e, c, id=f"{e}-{c}", marks=marks))
    return out


@pytest.mark.parametrize("entry, case", _params(POSE_ENTRIES, POSE_CASES))
def test_pose_entry_points(entry, case):
    fn, must = POSE_CASES[case]
    if getattr(fn, "scene", False):
        args, bad = fn(entry)
    else:
        args, bad = fn(_scene(entry, "generic"))
    names = (
        (bad,) if bad is not None and case != "mismatched N" else (*_scene(entry, "generic"), entry)
    )
    _judge(entry, lambda: POSE_ENTRIES[entry](args), names, must)


@pytest.mark.parametrize("entry, case", _params(POINT_ENTRIES, POINT_CASES))
def test_point_entry_points(entry, case):
    fn, must = POINT_CASES[case]
    args, bad = fn(_points_scene(entry))
    names = (
        (bad,)
        if bad is not None and must == "error" and case != "mismatched batch"
        else (*_points_scene(entry), entry)
    )
    _judge(entry, lambda: POINT_ENTRIES[entry](args), names, must)


def test_rounded_and_float32_poses_calibrate_to_the_truth():
    """Beyond "ok": 6-decimal and float32 pose sets (|R^T R - I| ~ 1e-6, refused before) give the
    noise-free answer to rounding level, and the correction applied is reported."""
    T = _scene("pivot_calibration", "generic")["T_cam_marker"]
    for Tq, tol in ((np.round(T, 6), 1e-3), (T.astype(np.float32), 1e-3)):
        f = jc.pivot_calibration(Tq)
        assert f.status == "ok" and 1e-9 < f.input_correction < 1e-5
        np.testing.assert_allclose(f.tip, [4.0, -3.0, 140.0], atol=tol)
        np.testing.assert_allclose(f.pivot, [20.0, 30.0, -900.0], atol=tol)
        assert "largest correction" in f.summary()


@pytest.mark.slow
def test_rounded_laser_poses_calibrate_to_the_truth():
    a = _scene("calibrate_laser", "generic")
    f = jc.calibrate_laser(np.round(a["T_base_flange"], 6), np.round(a["distances"], 6))
    assert f.status == "ok" and f.input_correction > 1e-9
    assert np.all(
        np.abs(np.asarray(f.origin) - [10.0, -5.0, 60.0]) < 5 * np.asarray(f.std[:3]) + 1e-6
    )


# ----------------------------------------------------------------------------- io.load_poses
def _matrix_csv(T) -> str:
    header = ",".join(f"m{i}{j}" for i in range(4) for j in range(4))
    return header + "\n" + "".join(",".join(repr(float(v)) for v in M.ravel()) + "\n" for M in T)


def _file_cases():
    G = _hand_eye_scene("generic")[0]
    reflect, scaled, bottom = G.copy(), G.copy(), G.copy()
    reflect[1, :3, :3] = reflect[1, :3, :3] @ np.diag([1, 1, -1.0])
    scaled[1, :3, :3] *= 1.01
    bottom[1, 3] = [0, 0, 0.5, 1]
    header = ",".join(f"m{i}{j}" for i in range(4) for j in range(4))
    rows = _matrix_csv(G).splitlines()[1:]
    return {
        "NaN": (header + "\n" + rows[0].replace(rows[0].split(",")[3], "nan", 1) + "\n", "error"),
        "inf": (header + "\n" + rows[0].replace(rows[0].split(",")[3], "inf", 1) + "\n", "error"),
        "3x4 (12 columns)": ("\n".join(",".join(r.split(",")[:12]) for r in rows) + "\n", "error"),
        "N=0 (header only)": (header + "\n", "error"),
        "empty file": ("", "error"),
        "N=2": (_matrix_csv(G[:2]), "ok"),
        "reflection (det -1)": (_matrix_csv(reflect), "error"),
        "scaled rotation": (_matrix_csv(scaled), "error"),
        "bad bottom row": (_matrix_csv(bottom), "error"),
        "string cell": (_matrix_csv(G).replace(rows[2].split(",")[5], "abc", 1), "error"),
        "ragged row": (_matrix_csv(G) + "1,2,3\n", "error"),
        "rounded to 6 decimals": (
            header + "\n" + "".join(",".join(f"{v:.6f}" for v in M.ravel()) + "\n" for M in G),
            "ok",
        ),
        "float32": (_matrix_csv(G.astype(np.float32)), "ok"),
        "integers": (
            header
            + "\n"
            + "".join(
                ",".join(str(int(v)) for v in M.ravel()) + "\n" for M in _robot("integers", N)
            ),
            "ok",
        ),
        "1e9-scale translations": (_matrix_csv(_big(G)), "ok"),
        "pure translations": (_matrix_csv(_robot("pure translations", N)), "ok"),
        "json float32": (json.dumps({"poses": G.astype(np.float32).astype(float).tolist()}), "ok"),
        "json 3x4": (json.dumps({"poses": G[:, :3].tolist()}), "error"),
        "json strings": (json.dumps({"poses": [["a"] * 4] * 4}), "error"),
        "json not a list": (json.dumps({"poses": 3}), "error"),
    }


def _big(G):
    G = G.copy()
    G[:, :3, 3] *= 1e9
    return G


FILE_CASES = _file_cases()


@pytest.mark.parametrize("case", list(FILE_CASES))
def test_load_poses_on_files(tmp_path, case):
    text, must = FILE_CASES[case]
    path = tmp_path / ("poses.json" if case.startswith("json") else "poses.csv")
    path.write_text(text)
    outcome = None
    try:
        s = jc.io.load_poses(path)
    except (ValueError, TypeError) as exc:
        assert str(path) in str(exc), f"message does not name the file: {exc}"
        outcome = "error"
    else:
        assert np.all(np.isfinite(s.T)) and s.T.shape[1:] == (4, 4)
        R = s.T[:, :3, :3]
        np.testing.assert_allclose(
            np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12
        )
        outcome = "ok"
    OUTCOMES[outcome] += 1
    assert outcome == must, (case, outcome)


# ------------------------------------------------------------------------------------ the CLI
def _cli_cases():
    G, C = _hand_eye_scene("generic")
    refl = C.copy()
    refl[2, :3, :3] = refl[2, :3, :3] @ np.diag([1, 1, -1.0])
    six = lambda T: "".join(  # noqa: E731
        ",".join(f"{v:.6f}" for v in M.ravel()) + "\n" for M in T
    )
    header = ",".join(f"m{i}{j}" for i in range(4) for j in range(4)) + "\n"
    pts = _points_scene("fit_plane")["points"]
    return {
        # name: (command, files {name: text}, expected exit, file the message must name)
        "hand-eye rounded to 6 decimals": (
            "hand-eye",
            {"robot": header + six(G), "sensor": header + six(C)},
            0,
            None,
        ),
        "hand-eye reflection in sensor file": (
            "hand-eye",
            {"robot": _matrix_csv(G), "sensor": _matrix_csv(refl)},
            1,
            "sensor",
        ),
        "hand-eye mismatched N": (
            "hand-eye",
            {"robot": _matrix_csv(G), "sensor": _matrix_csv(C[:-1])},
            1,
            "sensor",
        ),
        "hand-eye N=2": (
            "hand-eye",
            {"robot": _matrix_csv(G[:2]), "sensor": _matrix_csv(C[:2])},
            1,
            None,
        ),
        "hand-eye NaN": (
            "hand-eye",
            {
                "robot": _matrix_csv(G).replace(repr(float(G[0, 0, 3])), "nan"),
                "sensor": _matrix_csv(C),
            },
            1,
            "robot",
        ),
        "hand-eye string cell": (
            "hand-eye",
            {"robot": _matrix_csv(G), "sensor": header + "a," * 15 + "b\n"},
            1,
            "sensor",
        ),
        "hand-eye missing file": ("hand-eye", {"robot": _matrix_csv(G)}, 1, "sensor"),
        "pivot rounded to 6 decimals": (
            "pivot",
            {"poses": header + six(_scene("pivot_calibration", "generic")["T_cam_marker"])},
            0,
            None,
        ),
        "pivot single-axis rotations": (
            "pivot",
            {
                "poses": _matrix_csv(
                    _scene("pivot_calibration", "single-axis rotations")["T_cam_marker"]
                )
            },
            1,
            None,
        ),
        "plane NaN point": (
            "plane",
            {
                "points": "x,y,z\n"
                + "".join(f"{a},{b},{c}\n" for a, b, c in pts).replace(str(pts[1, 1]), "nan")
            },
            1,
            "points",
        ),
        "plane two points": ("plane", {"points": "x,y,z\n1,2,3\n4,5,6\n"}, 1, None),
        "plane float32 points": (
            "plane",
            {"points": "x,y,z\n" + "".join(f"{a},{b},{c}\n" for a, b, c in pts.astype(np.float32))},
            0,
            None,
        ),
    }


CLI_CASES = _cli_cases()
_CLI_FLAGS = {"robot": "--robot", "sensor": "--sensor", "poses": "--poses", "points": "--points"}


@pytest.mark.parametrize("case", list(CLI_CASES))
def test_cli_on_files(tmp_path, capsys, case):
    command, files, want, names = CLI_CASES[case]
    argv = ["calibrate", command]
    flags = {"hand-eye": ("robot", "sensor"), "pivot": ("poses",), "plane": ("points",)}[command]
    for f in flags:
        path = tmp_path / f"{f}.csv"
        if f in files:
            path.write_text(files[f])
        argv += [_CLI_FLAGS[f], str(path)]
    try:
        code = cli_main(argv)
    except SystemExit as exc:  # argparse
        code = exc.code
    err = capsys.readouterr().err
    assert code == want, (case, code, err)
    if want != 0:
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert lines and "Traceback" not in err, err
        if names is not None:
            assert f"{names}.csv" in err, err
    OUTCOMES["ok" if code == 0 else "error"] += 1


def test_zz_report_outcome_counts():
    """Prints the corpus size and outcome counts (run with ``-s``); runs last in this file."""
    total = sum(OUTCOMES.values())
    print(
        f"\nbad-input corpus: {total} cases judged: "
        + ", ".join(f"{k} {v}" for k, v in sorted(OUTCOMES.items()))
    )
    print("flagged: " + "; ".join(FLAGGED))
    assert total > 0


def test_rounded_poses_under_jit_are_snapped_as_eagerly():
    """6-decimal poses (|R^T R - I| ~ 1e-6) are snapped onto SE(3) at the Python boundary; under
    ``jit`` they were passed on as they were, and the answers moved: Park's t_X was off by
    7.1e-5 mm from the truth under jit against 8.0e-6 eagerly, robot_world_hand_eye's X 2.3e-4
    against 6.6e-5 (other data). Now jit gives the eager answer (numpy's SVD polar factor there), to
    1e-8, right to rounding level (5e-7 rad on 500 mm lever arms)."""
    import jax

    from jaxcal.lie import se3

    kx, ky, kg = jax.random.split(jax.random.PRNGKey(61), 3)
    X, Y = se3.random(kx, (), 100.0), se3.random(ky, (), 1000.0)
    G = se3.random(kg, (10,), 500.0)
    C = se3.inverse(X) @ se3.inverse(G) @ Y  # eye in hand: G X C = Y (T_base_target)
    Gr, Cr = np.round(np.asarray(G), 6), np.round(np.asarray(C), 6)
    calls = {
        "park": lambda G, C: jc.hand_eye(G, C, method="park").X,
        "lm": lambda G, C: jc.hand_eye(G, C).X,
        "robot_world": lambda G, C: jc.robot_world_hand_eye(G, C).X,
    }
    for name, fn in calls.items():
        eager, traced = np.asarray(fn(Gr, Cr)), np.asarray(jax.jit(fn)(Gr, Cr))
        np.testing.assert_allclose(traced, eager, atol=1e-8, err_msg=name)
        assert np.abs(traced[:3, 3] - np.asarray(X)[:3, 3]).max() < 5e-4, name


def test_float32_poses_under_jit():
    """float32 poses, accepted eagerly (converted to float64), raised TypeError under jit ("cond
    branches must have equal output types": float32 data met float64 constants in the solvers'
    loops) for hand_eye, solve_axxb and robot_world_hand_eye. Now the eager answer, near the truth
    at float32 rounding (1e-7 relative on 500 mm)."""
    import jax

    from jaxcal.lie import se3

    kx, ky, kg = jax.random.split(jax.random.PRNGKey(72), 3)
    X, Y = se3.random(kx, (), 100.0), se3.random(ky, (), 1000.0)
    G = se3.random(kg, (10,), 500.0)
    C = se3.inverse(X) @ se3.inverse(G) @ Y
    A, B = se3.inverse(G[:-1]) @ G[1:], C[:-1] @ se3.inverse(C[1:])
    G32, C32, A32, B32 = (np.asarray(T, np.float32) for T in (G, C, A, B))
    calls = {
        "hand_eye": (lambda G, C: jc.hand_eye(G, C).X, G32, C32),
        "solve_axxb park": (lambda A, B: jc.solve_axxb(A, B, method="park").X, A32, B32),
        "robot_world": (lambda G, C: jc.robot_world_hand_eye(G, C).X, G32, C32),
    }
    for name, (fn, P, Q) in calls.items():
        traced = jax.jit(fn)(P, Q)
        assert traced.dtype == np.float64, name
        np.testing.assert_allclose(
            np.asarray(traced), np.asarray(fn(P, Q)), atol=1e-8, err_msg=name
        )
        assert np.abs(np.asarray(traced) - np.asarray(X)).max() < 1e-3, name
