"""Kinematic identification through the one least-squares driver: joint offsets, link-parameter
errors, base frame ``T_tracker_base`` and tool frame ``T_flange_tool`` (or a tool point), from 6-D
tracker poses, 3-D points or plane contacts."""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _checks, _linalg as la
from ..lie import _se3 as se3
from ..solve import Pose, least_squares
from ..solve._manifold import retract
from ..solve._result import Result, Statistics
from ._identifiability import rank_revealing
from ._model import KinematicModel

KINDS = ("pose", "point", "plane")
_POSE_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz")


# ------------------------------------------------------------------------------------ residuals
class _Residual(eqx.Module):
    """Residuals of one measurement kind; the free parameter indices are static (one compile)."""

    kind: str = eqx.field(static=True)
    free: tuple[int, ...] = eqx.field(static=True)
    n_params: int = eqx.field(static=True)
    inverse: bool = eqx.field(static=True, default=False)  # the data are inv(T_tracker_tool)

    def model(self, nominal: KinematicModel, params: Array) -> KinematicModel:
        e = jnp.zeros(self.n_params, jnp.result_type(params, float))
        if self.free:
            e = e.at[jnp.array(self.free)].set(params)
        return nominal.perturb(e)

    def predict(self, x, nominal, q, plane_basis=None):
        m = self.model(nominal, x["params"])
        F = m.forward(q)
        if self.kind == "pose":
            return _as_T(x["base"]) @ F @ _as_T(x["tool"])
        if self.kind == "point":
            return se3.apply(_as_T(x["base"]) @ F, x["tool"])
        return se3.apply(F, x["tool"])

    def __call__(self, x, args):
        nominal, q, meas = args["model"], args["q"], args["meas"]
        pred = self.predict(x, nominal, q)
        if self.kind == "pose":
            # Compared in the measured pose's own frame, where a tracker's (or camera's) noise is.
            return se3.log(se3.inverse(meas) @ (se3.inverse(pred) if self.inverse else pred))
        if self.kind == "point":
            return pred - meas
        n, d = _planes(x["planes"], args["plane_basis"])
        dist = pred @ n.T - d  # (N, K): every point against every plane
        return jnp.sum(meas * dist, -1, keepdims=True)  # meas: one-hot plane labels (N, K)


def _as_T(leaf):
    return leaf.T if isinstance(leaf, Pose) else leaf


def _planes(u: Float[Array, "K 3"], basis: Float[Array, "K 3 3"]):
    """Plane unknowns ``[u1, u2, offset]`` about a reference normal ``basis[:, 0]`` (tangent
    directions ``basis[:, 1:]``): unit normals ``(K, 3)`` and offsets ``(K,)``."""
    n = basis[:, 0] + u[:, 0:1] * basis[:, 1] + u[:, 1:2] * basis[:, 2]
    return n / jnp.linalg.norm(n, axis=-1, keepdims=True), u[:, 2]


# ------------------------------------------------------------------------------ initial guesses
def _horn(a: Array, b: Array) -> Array:
    """``T`` minimising ``sum |T a_i - b_i|^2`` (Horn 1987, via
    :func:`jaxcal._linalg.nearest_rotation`)."""
    ca, cb = a.mean(0), b.mean(0)
    R = la.nearest_rotation((b - cb).T @ (a - ca))
    return se3.from_rt(R, cb - R @ ca)


def _initial_frames(kind: str, F: Array, meas: Array, tool0: Array, rounds: int = 3):
    """Alternate base (Horn on positions) and tool (average) estimates from the nominal model."""
    if kind == "pose":
        X = tool0
        for _ in range(rounds):
            B = _horn(se3.apply(F, X[:3, 3]), meas[:, :3, 3])
            Xi = se3.inverse(B @ F) @ meas
            X = se3.from_rt(la.nearest_rotation(jnp.sum(Xi[:, :3, :3], 0)), Xi[:, :3, 3].mean(0))
        return B, X
    t = tool0
    for _ in range(rounds):
        B = _horn(se3.apply(F, t), meas)
        # Tool point: least squares of R_i t = inv(B) p_i - p_flange_i over the stations.
        rhs = se3.apply(se3.inverse(B), meas) - F[:, :3, 3]
        A = F[:, :3, :3]
        t = la.lstsq(A.reshape(-1, 3), rhs.reshape(-1))
    return B, t


def _initial_planes(points: Array, onehot: Array):
    """Per plane: reference normal basis (K, 3, 3) from the scatter of its points, offsets (K,)."""
    w = onehot / jnp.maximum(onehot.sum(0), 1.0)
    c = w.T @ points  # (K, 3)

    def one(ck, wk):
        d = points - ck
        S = (d * wk[:, None]).T @ d
        _, V = la.eigh_ad(S)
        return V[:, ::-1].T  # rows: normal (smallest), then two in-plane directions

    basis = jax.vmap(one)(c, w.T)
    basis = jnp.concatenate([basis[:, 2:3], basis[:, 0:1], basis[:, 1:2]], 1)
    d = jnp.sum(basis[:, 0] * c, -1)
    return basis, d


# ----------------------------------------------------------------------------------- result
class KinematicCalibration(Result):
    """Identified kinematics with covariance and identifiability report.

    Attributes:
        model: the calibrated model (same type and convention as the nominal one).
        base: ``(4, 4)`` ``T_tracker_base`` (``"pose"``/``"point"``; identity for ``"plane"``).
        tool: ``(4, 4)`` ``T_flange_tool``; for ``"point"``/``"plane"`` data only its translation
        (the
            tool point) is identified and the rotation is the identity.
        planes: ``(K, 4)`` identified planes ``[n, d]`` (``n . p = d`` in the base frame),
        ``"plane"``. errors: ``(k,)`` identified link-parameter errors (nominal + errors =
        calibrated), ordered as
            the link parameters in :attr:`names`.
        covariance, std: over the identified unknowns in the order of :attr:`names` (rad, length;
            pose blocks are right perturbations ``[rotation, translation]``).
        names: e.g. ``"base.rx"``, ``"tool.tz"``, ``"a2"``, ``"theta_offset3"``, ``"plane1.d"``.
        fixed: ``{name: reason}`` of the parameters held at their nominal values.
        observability: ``{"O1", "O2", "O3", "O4", "O5", "condition"}`` of the unit-scaled Jacobian.
        rms_before, rms_after: residual RMS of the nominal and calibrated models (position residuals
            in the data's unit for every kind; rotation residuals in rad for ``"pose"``).
        solution: the :class:`jaxcal.solve.Solution` of the identification.
        rank, condition, noise_variance, num_steps, status_code, unit: of that solve
            (:class:`jaxcal.solve.Result`).
    """

    model: KinematicModel
    base: Float[Array, "4 4"]
    tool: Float[Array, "4 4"]
    planes: Array
    errors: Array
    rms_before: Array
    rms_after: Array
    solution: object
    kind: str = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)
    fixed_items: tuple[tuple[str, str], ...] = eqx.field(static=True)
    observability_items: tuple[tuple[str, float], ...] = eqx.field(static=True)

    @property
    def fixed(self) -> dict[str, str]:
        """``{name: reason}`` of the parameters not identified."""
        return dict(self.fixed_items)

    @property
    def observability(self) -> dict[str, float]:
        """Observability indices (empty when computed under ``jit``/``vmap``)."""
        return dict(self.observability_items)

    @property
    def correlation(self) -> Array:
        """Correlation matrix of :attr:`covariance`."""
        s = jnp.where(jnp.isfinite(self.std) & (self.std > 0), self.std, jnp.nan)
        return self.covariance / (s[..., :, None] * s[..., None, :])

    def predict(self, q: Float[Array, "... n"]):
        """Predicted measurements at configurations ``q``: ``(..., 4, 4)`` ``T_tracker_tool`` for
        ``"pose"``, ``(..., 3)`` tool points in the tracker frame for ``"point"``, tool points in
        the base frame for ``"plane"``."""
        F = self.model.forward(q)
        if self.kind == "pose":
            return self.base @ F @ self.tool
        return se3.apply(self.base @ F, self.tool[..., :3, 3])

    def title(self) -> str:
        return "kinematic calibration"

    def _summary_lines(self) -> list[str]:
        """Table of the identified parameters with 1-sigma (angles in degrees, lengths in the data's
        unit), the fixed ones and why, observability and before/after residuals."""
        return _summary_lines(self)


def _is_angle_name(name: str) -> bool:
    last = name.split(".")[-1]
    return last in ("rx", "ry", "rz") or name.rstrip("0123456789") in (
        "theta_offset",
        "alpha",
        "beta",
    )


def _summary_lines(r: KinematicCalibration) -> list[str]:
    u = r.unit or "(data unit)"
    lines = [
        f"kinematic calibration ({r.kind} data, {r.model.convention} model"
        f"{' ' + r.model.name if r.model.name else ''}): {r.status}"
    ]
    rb, ra = np.asarray(r.rms_before), np.asarray(r.rms_after)
    lines.append(f"position residual rms: nominal {rb[0]:.4g} {u} -> calibrated {ra[0]:.4g} {u}")
    if r.kind == "pose":
        lines.append(
            f"rotation residual rms: nominal {np.rad2deg(rb[1]):.4g} deg -> calibrated "
            f"{np.rad2deg(ra[1]):.4g} deg"
        )
    obs = r.observability
    if obs:
        lines.append("observability: " + "  ".join(f"{k} {v:.3g}" for k, v in obs.items()))
    lines.append(f"{'parameter':<16}{'value':>14}{'1-sigma':>12}  unit")
    values = _named_values(r)
    std = np.asarray(r.std)
    for i, nm in enumerate(r.names):
        ang = _is_angle_name(nm) and not nm.startswith("plane")
        scale = 180.0 / np.pi if ang else 1.0
        lines.append(
            f"{nm:<16}{values[i] * scale:>14.6g}{std[i] * scale:>12.3g}  {'deg' if ang else u}"
        )
    if r.fixed:
        lines.append("fixed (not identified):")
        lines += [f"  {nm:<16}{why}" for nm, why in r.fixed.items()]
    return lines


def _named_values(r: KinematicCalibration) -> np.ndarray:
    """Value of each named unknown: link errors; for base/tool ``rx, ry, rz`` the rotation vector
    (rad) and ``tx, ty, tz`` (or ``x, y, z``) the translation of ``T_tracker_base`` /
    ``T_flange_tool`` (not the translation part of ``se3.log``, which differs from it by the SE(3)
    left Jacobian: 1500 against 616 mm for a base 132 deg about z); planes' ``d``."""

    def pose_values(T):
        T = np.asarray(T)
        return np.concatenate([np.asarray(se3.log(T))[:3], T[:3, 3]])

    out = []
    lb, lt = pose_values(r.base), pose_values(r.tool)
    err = np.asarray(r.errors)
    k = 0
    planes = np.asarray(r.planes)
    for nm in r.names:
        head, _, tail = nm.partition(".")
        if head == "base":
            out.append(lb[_POSE_NAMES.index(tail)])
        elif head == "tool":
            out.append(
                lt[_POSE_NAMES.index(tail)]
                if tail in _POSE_NAMES
                else np.asarray(r.tool)[:3, 3]["xyz".index(tail)]
            )
        elif head.startswith("plane"):
            j = int(head[5:]) - 1
            out.append(planes[j, 3] if tail == "d" else np.nan)
        else:
            out.append(err[k])
            k += 1
    return np.array(out)


# ------------------------------------------------------------------------------ entry point
def _candidates(model: KinematicModel) -> list[int]:
    """Error-vector entries that are part of the model's parameterisation."""
    if model.convention == "poe":
        return list(range(model.n_parameters))
    out = []
    for i in range(model.n_joints):
        for k, f in enumerate(("theta_offset", "d", "a", "alpha", "beta")):
            hay = (i + 1) in model.hayati
            if (f == "beta" and not hay) or (f == "d" and hay):
                continue
            out.append(5 * i + k)
    return out


def _validate(model, q, measurements, kind):
    if not isinstance(model, KinematicModel):
        raise TypeError(
            f"calibrate_kinematics: model must be a KinematicModel, got {type(model).__name__}"
        )
    if kind not in KINDS:
        raise ValueError(f"calibrate_kinematics: kind must be one of {KINDS}, got {kind!r}")
    qa = _checks.as_numpy("q", q)
    n = model.n_joints
    if qa.ndim != 2:
        raise ValueError(f"calibrate_kinematics: q must have shape (N, {n}), got {qa.shape}")
    if qa.shape[1] != n:
        raise ValueError(
            f"calibrate_kinematics: q has {qa.shape[1]} columns but the model "
            f"{model.name or ''} has {n} joints"
        )
    _checks.check_finite("q", qa)
    lo, hi = np.asarray(model.lower), np.asarray(model.upper)
    bad = (qa < lo - 1e-9) | (qa > hi + 1e-9)
    if bad.any():
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise ValueError(
            f"calibrate_kinematics: q[{i}, {j}] = {qa[i, j]:.6g} is outside joint {j + 1}'s "
            f"limits [{lo[j]:.6g}, {hi[j]:.6g}] ({int(bad.any(1).sum())} configurations "
            "outside the limits)"
        )
    N = qa.shape[0]
    if kind == "pose":
        _checks.check_poses("measurements", measurements, min_count=1)
        shape = np.shape(measurements)
        if shape[:-2] != (N,):
            raise ValueError(
                f"calibrate_kinematics: measurements must be ({N}, 4, 4) poses, got {shape}"
            )
    elif kind == "point":
        arr = _checks.as_numpy("measurements", measurements)
        if arr.shape != (N, 3):
            raise ValueError(
                f"calibrate_kinematics: measurements must be ({N}, 3) points, got {arr.shape}"
            )
        _checks.check_finite("measurements", arr)
    else:
        arr = np.asarray(measurements)
        if arr.shape != (N,) or not np.issubdtype(arr.dtype, np.integer) or (arr < 0).any():
            raise ValueError(
                f"calibrate_kinematics: for kind='plane' measurements are ({N},) "
                f"non-negative integer plane labels, got shape {arr.shape}, dtype {arr.dtype}"
            )


def calibrate_kinematics(
    model: KinematicModel,
    q: Float[Array, "N n"],
    measurements,
    kind: str = "pose",
    *,
    base=None,
    tool=None,
    sigma=None,
    fixed=None,
    identify_base: bool = True,
    rank_tol: float = 1e-8,
    method: str = "lm",
    max_steps: int = 64,
    recentre: int = 0,
    rtol: float = 1e-12,
    atol: float = 1e-14,
    unit: str | None = None,
    _report_only: bool = False,
    _inverse: bool = False,
) -> KinematicCalibration:
    """Identify a serial robot's kinematic errors from measurements at joint configurations ``q``.

    Args:
        model: nominal :class:`KinematicModel` (lengths in the data's unit, e.g. ``robot(name,
        "mm")``). q: ``(N, n)`` joint configurations (rad / length), inside the model's joint
        limits. measurements: ``kind="pose"``: ``(N, 4, 4)`` ``T_tracker_tool`` (a 6-D tracker);
            ``"point"``: ``(N, 3)`` tool points in the tracker frame (a laser tracker's reflector);
            ``"plane"``: ``(N,)`` integer labels: the tool point touched plane ``label`` (unknown
            planes, closed loop; the base frame is then not observable and not identified).
        base, tool: initial ``T_tracker_base`` (4, 4) and ``T_flange_tool`` (4, 4) or tool point
        (3,);
            by default estimated in closed form from the nominal model (tool from the flange).
        sigma: measurement 1-sigma: ``(rotation_rad, length)`` for poses, a length for
        points/planes.
            Given: the covariance uses it (``noise="known"``); omitted: the noise is estimated (for
            poses a rotation and a translation level, each its own).
        fixed: names (or a ``{name: reason}`` dict, e.g. a previous result's ``.fixed``) to hold at
            nominal. Eagerly, the data decide the rest (rank-revealing QR at the start, in the order
            base, tool, planes, then joint by joint); under ``jit``/``vmap`` ``fixed`` is required
            and used as given.
        identify_base: identify ``base`` (otherwise it is held at the given ``base``).
        rank_tol: relative size below which a unit-scaled Jacobian column counts as redundant.
        method, max_steps, recentre, rtol, atol: passed to :func:`jaxcal.least_squares`
            (the closed-form start is good, so no re-centring by default).
        unit: the data's length unit for reports (default: the model's).

    Returns:
        :class:`KinematicCalibration`.
    """
    eager = not _checks.is_traced(q, measurements, base, tool, model)
    if eager:
        _validate(model, q, measurements, kind)
    elif fixed is None:
        raise ValueError(
            "calibrate_kinematics: under jit/vmap pass fixed= (e.g. the .fixed of an eager "
            "result on the same configurations)"
        )
    if not identify_base and kind != "plane" and base is None:
        raise ValueError("calibrate_kinematics: identify_base=False needs base=")
    _checks.check_rank_tol("calibrate_kinematics: rank_tol", rank_tol)
    q = jnp.asarray(q, dtype=jnp.result_type(float))
    pnames = model.parameter_names
    user_fixed = {}
    if fixed is not None:
        items = (
            fixed.items()
            if isinstance(fixed, dict)
            else ((nm, "fixed by the user") for nm in fixed)
        )
        user_fixed = {str(nm): str(why) for nm, why in items}
    unknown = [nm for nm in user_fixed if nm not in pnames]
    if unknown:
        raise ValueError(
            f"calibrate_kinematics: fixed names {unknown} are not parameters of the model "
            f"(e.g. {', '.join(pnames[:5])}, ...)"
        )
    nominal = eqx.tree_at(
        lambda m: (m.lower, m.upper), model, (jnp.zeros(model.n_joints), jnp.zeros(model.n_joints))
    )
    N = q.shape[0]

    if kind == "pose":
        meas = jnp.asarray(measurements, dtype=q.dtype)
        if eager:
            meas = jnp.asarray(_checks.nearest_rigid(np.asarray(meas)))
    elif kind == "point":
        meas = jnp.asarray(measurements, dtype=q.dtype)
    else:
        if _checks.is_traced(measurements):
            raise ValueError("calibrate_kinematics: plane labels must be concrete (not traced)")
        labels = np.asarray(measurements)
        counts = np.bincount(labels)
        if (counts < 3).any():
            raise ValueError(
                f"calibrate_kinematics: plane {int(np.argmin(counts))} has "
                f"{int(counts.min())} contacts; every plane needs at least 3"
            )
        meas = jax.nn.one_hot(jnp.asarray(labels), counts.size, dtype=q.dtype)
    if kind == "pose":
        tool0 = None if tool is None else jnp.asarray(tool, q.dtype)
        if tool0 is not None and eager:
            _checks.check_poses("tool", tool0)
    else:
        tool0 = jnp.zeros(3, q.dtype) if tool is None else jnp.asarray(tool, q.dtype)
        tool0 = tool0[:3, 3] if tool0.shape == (4, 4) else tool0
    base0 = None if base is None else jnp.asarray(base, q.dtype)
    if base0 is not None and eager:
        _checks.check_poses("base", base0)
    sig = None if sigma is None else jnp.atleast_1d(jnp.asarray(sigma, q.dtype))
    if sig is not None and sig.shape != ((2,) if kind == "pose" else (1,)):
        raise ValueError(
            "calibrate_kinematics: sigma is (rotation_rad, length) for poses, a length for "
            f"points and planes; got {sigma!r}"
        )
    if sig is not None and not _checks.is_traced(sig):
        for v in np.asarray(sig):
            _checks.check_positive("calibrate_kinematics: sigma", v)
    cfg = _Config(kind, identify_base or kind == "plane", sig is not None, bool(_inverse))
    x0, args, w = _start(cfg, nominal, q, meas, base0, tool0, sig)
    if not cfg.identify_base and kind != "plane":
        x0 = {k: v for k, v in x0.items() if k != "base"}

    # Which parameters the data determine (eager), else the caller's fixed set.
    frame_names = _frame_names(x0, kind)
    observ: dict[str, float] = {}
    reasons: dict[str, str] = dict(user_fixed)
    cand = [i for i in _candidates(model) if pnames[i] not in user_fixed]
    if kind == "plane":
        # Points on unknown planes fix the robot only up to size (p -> s p, d -> s d): hold the
        # longest nominal length at nominal as the scale.
        lengths = [
            i
            for i in cand
            if pnames[i].rstrip("0123456789") in ("a", "d")
            or pnames[i].split(".")[-1] in ("tx", "ty", "tz")
        ]
        if lengths:
            nom = np.abs(np.asarray(model.links).ravel())
            if model.convention == "poe":
                nom = np.linalg.norm(np.asarray(model.links)[:, 3:], axis=1).repeat(6)
            i_scale = max(lengths, key=lambda i: nom[i])
            reasons[pnames[i_scale]] = (
                "sets the scale: plane contacts determine the robot only up "
                "to its size (held at nominal)"
            )
            cand = [i for i in cand if i != i_scale]
    if eager:
        full = _Residual(kind, tuple(cand), model.n_parameters, bool(_inverse))
        x_full = dict(x0, params=jnp.zeros(len(cand), q.dtype))
        order_names = _leaf_names(x_full, kind, [pnames[i] for i in cand])
        J = np.asarray(_identification_jacobian(_with_base(full, args), x_full, args, w))
        prio = [i for i, nm in enumerate(order_names) if nm in frame_names] + [
            i for i, nm in enumerate(order_names) if nm not in frame_names
        ]
        ident = rank_revealing(J, order_names, prio, rank_tol)
        observ = ident.indices
        bad_frames = [order_names[i] for i in ident.dropped if order_names[i] in frame_names]
        if bad_frames:
            raise ValueError(
                f"calibrate_kinematics: the measurements cannot determine "
                f"{', '.join(bad_frames)} ({N} configurations): add configurations that "
                "move every joint"
            )
        for i, why in ident.dropped.items():
            reasons[order_names[i]] = why
        if cand and len(ident.kept) == len(frame_names):
            raise ValueError(
                "calibrate_kinematics: the data determine none of the kinematic parameters "
                "(only the base/tool frames): add configurations that move every joint"
            )
    free = tuple(i for i in cand if pnames[i] not in reasons)
    if _report_only:
        return IdentifiabilityReport(
            tuple(pnames[i] for i in free),
            {nm: reasons[nm] for nm in pnames if nm in reasons},
            observ,
        )
    resid = _with_base(_Residual(kind, free, model.n_parameters, bool(_inverse)), args)
    x0 = dict(x0, params=jnp.zeros(len(free), q.dtype))
    u = unit if unit is not None else model.unit
    sol = least_squares(
        resid,
        x0,
        args,
        method=method,
        weights=w,
        noise="estimate" if sigma is None else "known",
        # Estimated pose noise: rotation and translation levels each their own (the spread-scaled
        # weights only start it); one level for both misweighted them (docs/kinematics.md).
        noise_groups=(0, 0, 0, 1, 1, 1) if sigma is None and kind == "pose" else None,
        recentre=recentre,
        max_steps=max_steps,
        rtol=rtol,
        atol=atol,
        unit=u,
    )
    base_hat, tool_hat, planes, e_full, rms_before, rms_after = _finish(resid, x0, sol.x, args)
    names = _leaf_names(x0, kind, [pnames[i] for i in free])
    fixed_items = tuple((nm, reasons[nm]) for nm in pnames if nm in reasons)
    return KinematicCalibration(
        model=model.perturb(e_full),
        base=base_hat,
        tool=tool_hat,
        planes=planes,
        errors=sol.x["params"],
        rms_before=rms_before,
        rms_after=rms_after,
        solution=sol,
        **Statistics.of(sol)._asdict(),
        kind=kind,
        names=tuple(names),
        fixed_items=fixed_items,
        observability_items=tuple(observ.items()),
        unit=u,
    )


class IdentifiabilityReport(NamedTuple):
    """What the data determine. ``identified``: link-parameter names that will be identified;
    ``fixed``: ``{name: reason}``; ``observability``: indices O1..O5 and the condition number of the
    unit-scaled identification Jacobian (frames and identified parameters)."""

    identified: tuple[str, ...]
    fixed: dict[str, str]
    observability: dict[str, float]


def identifiability(
    model: KinematicModel, q, measurements, kind: str = "pose", **kwargs
) -> IdentifiabilityReport:
    """The identifiability analysis of :func:`calibrate_kinematics` alone (same arguments), without
    solving: which link parameters the data determine, which they cannot and why (eager only)."""
    return calibrate_kinematics(model, q, measurements, kind, _report_only=True, **kwargs)


class _Config(NamedTuple):
    kind: str
    identify_base: bool
    has_sigma: bool
    inverse: bool = False


@eqx.filter_jit
def _start(cfg: _Config, nominal: KinematicModel, q, meas, base0, tool0, sig):
    """Initial unknowns, solver args and residual weights (one compiled call)."""
    kind = cfg.kind
    F0 = nominal.forward(q)
    args = {"model": nominal, "q": q, "meas": meas}
    if kind == "plane":
        pts = se3.apply(F0, tool0)
        basis, d0 = _initial_planes(pts, meas)
        args["plane_basis"] = basis
        x0 = {
            "tool": tool0,
            "planes": jnp.concatenate([jnp.zeros((basis.shape[0], 2)), d0[:, None]], 1),
        }
        pos = pts
    else:
        start_tool = (
            (jnp.eye(4, dtype=q.dtype) if tool0 is None else tool0) if kind == "pose" else tool0
        )
        B_est, X_est = _initial_frames(
            kind, F0, se3.inverse(meas) if cfg.inverse else meas, start_tool
        )
        if tool0 is not None:
            X_est = tool0
        B0 = B_est if base0 is None else base0
        x0 = {"base": Pose(B0), "tool": Pose(X_est) if kind == "pose" else X_est}
        if not cfg.identify_base:
            args["base"] = B0
        pos = (se3.inverse(meas) if cfg.inverse else meas)[:, :3, 3] if kind == "pose" else meas
    length = jnp.sqrt(jnp.mean(jnp.sum((pos - pos.mean(0)) ** 2, -1)))
    if kind == "pose":
        if not cfg.has_sigma:
            w = jnp.concatenate([jnp.full(3, length), jnp.ones(3)])
        else:
            w = jnp.concatenate([jnp.full(3, 1 / sig[0]), jnp.full(3, 1 / sig[1])])
    else:
        w = jnp.ones(1, q.dtype) if not cfg.has_sigma else 1 / sig
    return x0, args, w


@eqx.filter_jit
def _identification_jacobian(res, x_full, args, w):
    """Jacobian of the weighted residuals w.r.t. every candidate unknown's tangent, at the start."""
    p = sum(
        6 if isinstance(v, Pose) else jnp.size(v)
        for v in jax.tree_util.tree_leaves(x_full, is_leaf=lambda z: isinstance(z, Pose))
    )

    def flat(delta):
        return (res(retract(x_full, delta), args) * w).ravel()

    return jax.jacfwd(flat)(jnp.zeros(p, args["q"].dtype))


@eqx.filter_jit
def _finish(resid, x0, x, args):
    """Identified frames, planes, the full error vector and before/after residual RMS."""
    inner = resid.inner if isinstance(resid, _WithBase) else resid
    kind, free = inner.kind, inner.free
    q = args["q"]
    base_hat = x["base"] if "base" in x else args.get("base", jnp.eye(4, dtype=q.dtype))
    tool_hat = x["tool"] if kind == "pose" else se3.from_rt(jnp.eye(3, dtype=q.dtype), x["tool"])
    e_full = jnp.zeros(inner.n_params, q.dtype)
    if free:
        e_full = e_full.at[jnp.array(free)].set(x["params"])
    if kind == "plane":
        n_hat, d_hat = _planes(x["planes"], args["plane_basis"])
        planes = jnp.concatenate([n_hat, d_hat[:, None]], 1)
    else:
        planes = jnp.zeros((0, 4), q.dtype)
    wrapped = {k: (Pose(v) if isinstance(x0[k], Pose) else v) for k, v in x.items()}

    def rms(xx):
        r = resid(xx, args)
        if kind == "pose":
            return jnp.stack(
                [
                    jnp.sqrt(jnp.mean(jnp.sum(r[:, 3:] ** 2, -1))),
                    jnp.sqrt(jnp.mean(jnp.sum(r[:, :3] ** 2, -1))),
                ]
            )
        return jnp.stack([jnp.sqrt(jnp.mean(jnp.sum(r**2, -1))), jnp.zeros((), r.dtype)])

    # The nominal model with the identified frames (poses/points) or its own start planes (planes).
    nominal_x = dict(wrapped if kind != "plane" else x0, params=jnp.zeros_like(x["params"]))
    return base_hat, tool_hat, planes, e_full, rms(nominal_x), rms(wrapped)


class _WithBase(eqx.Module):
    """Residual with a held (not identified) base frame taken from ``args["base"]``."""

    inner: _Residual

    def __call__(self, x, args):
        if "base" not in x:
            x = dict(x, base=Pose(args["base"]))
        return self.inner(x, args)


def _with_base(res: _Residual, args) -> _WithBase | _Residual:
    return _WithBase(res) if ("base" in args and res.kind != "plane") else res


def _frame_names(x0, kind) -> list[str]:
    out = []
    if "base" in x0:
        out += [f"base.{s}" for s in _POSE_NAMES]
    if kind == "plane":
        for j in range(x0["planes"].shape[0]):
            out += [f"plane{j + 1}.u", f"plane{j + 1}.v", f"plane{j + 1}.d"]
    out += [f"tool.{s}" for s in _POSE_NAMES] if kind == "pose" else ["tool.x", "tool.y", "tool.z"]
    return out


def _leaf_names(x0, kind, param_names) -> list[str]:
    """Tangent coordinate names in the pytree's leaf order (dict keys sorted: base, params, planes,
    tool)."""
    out = []
    frames = _frame_names(x0, kind)
    for key in sorted(x0):
        if key == "params":
            out += list(param_names)
        else:
            out += [nm for nm in frames if nm.startswith(key if key != "planes" else "plane")]
    return out


def candidate_jacobians(
    model: KinematicModel,
    q,
    kind: str = "pose",
    *,
    base=None,
    tool=None,
    sigma=None,
    fixed=None,
    rank_tol: float = 1e-8,
):
    """Whitened identification Jacobian blocks of candidate configurations, for pose-set design.

    The measurements are predicted with the nominal model (``base``/``tool``: expected
    ``T_tracker_base`` and ``T_flange_tool``, identity by default), so no data are needed yet.
    Returns ``(J, names)``: ``J`` is ``(N, d, p)`` (``d`` = 6 for poses, 3 for points) over the
    unknowns ``names`` that the candidates determine, ready for :func:`jaxcal.study.select_poses`
    (D-optimal choice of configurations).
    """
    if kind not in ("pose", "point"):
        raise ValueError(f"candidate_jacobians: kind must be 'pose' or 'point', got {kind!r}")
    _checks.check_rank_tol("candidate_jacobians: rank_tol", rank_tol)
    q = jnp.asarray(q, dtype=jnp.result_type(float))
    B = jnp.eye(4) if base is None else jnp.asarray(base, q.dtype)
    X = (
        (jnp.eye(4) if kind == "pose" else jnp.zeros(3))
        if tool is None
        else jnp.asarray(tool, q.dtype)
    )
    if kind == "point" and X.shape == (4, 4):
        X = X[:3, 3]
    F = model.forward(q)
    meas = B @ F @ X if kind == "pose" else se3.apply(B @ F, X)
    report = identifiability(
        model, q, meas, kind, base=B, tool=X, sigma=sigma, fixed=fixed, rank_tol=rank_tol
    )
    pnames = model.parameter_names
    free = tuple(pnames.index(nm) for nm in report.identified)
    sig = None if sigma is None else jnp.atleast_1d(jnp.asarray(sigma, q.dtype))
    nominal = eqx.tree_at(
        lambda m: (m.lower, m.upper), model, (jnp.zeros(model.n_joints), jnp.zeros(model.n_joints))
    )
    x0, args, w = _start(_Config(kind, True, sig is not None), nominal, q, meas, B, X, sig)
    x_full = dict(x0, params=jnp.zeros(len(free), q.dtype))
    J = _identification_jacobian(_Residual(kind, free, model.n_parameters), x_full, args, w)
    names = _leaf_names(x_full, kind, list(report.identified))
    d = 6 if kind == "pose" else 3
    return J.reshape(q.shape[0], d, -1), tuple(names)
