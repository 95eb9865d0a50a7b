"""Serial-chain kinematic models: nominal parameters, forward kinematics, geometric Jacobian.

One model type, :class:`KinematicModel`, covers standard DH, modified DH (Craig), Hayati's
variant for nearly parallel joints, and the product of exponentials (POE). Its parameters are arrays
(a pytree leaf each), so a model can be ``vmap``-ed over robots and differentiated; the convention,
joint types and the Hayati joints are static.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _checks
from ..lie import _se3 as se3, _so3 as so3
from . import _links

CONVENTIONS = ("standard", "modified", "poe")
DH_FIELDS = ("theta_offset", "d", "a", "alpha", "beta")
POE_FIELDS = ("rx", "ry", "rz", "tx", "ty", "tz")
_ANGLE_FIELDS = frozenset({"theta_offset", "alpha", "beta", "rx", "ry", "rz"})


class KinematicModel(eqx.Module):
    """A serial chain ``T_base_flange(q)``.

    Attributes:
        links: DH conventions: ``(n, 5)`` rows ``[theta_offset (rad), d, a, alpha (rad), beta
        (rad)]``
            (for ``"modified"`` row ``i`` holds Craig's ``a_{i-1}, alpha_{i-1}`` with joint ``i``'s
            ``theta, d``). POE: ``(n, 6)`` joint screws ``[omega, v]`` in the base frame at ``q =
            0``.
        mount: ``(4, 4)`` fixed transform from the base frame to the chain's first frame (DH) .
        flange: ``(4, 4)`` fixed transform from the last link frame to the flange (DH); for POE the
            home pose ``M = T_base_flange(0)``.
        lower, upper: ``(n,)`` joint limits (rad or length), ``+-inf`` when unknown.
        convention: ``"standard"``, ``"modified"`` or ``"poe"``.
        joint_types: ``"R"`` (revolute) or ``"P"`` (prismatic) per joint.
        hayati: 1-based joints whose ``d`` is replaced by Hayati's ``beta`` (DH only).
        name, unit: preset name (or ``""``) and the length unit of the tables.

    Lengths are in ``unit``; angles in radians.
    """

    links: Float[Array, "n k"]
    mount: Float[Array, "4 4"]
    flange: Float[Array, "4 4"]
    lower: Float[Array, " n"]
    upper: Float[Array, " n"]
    convention: str = eqx.field(static=True)
    joint_types: tuple[str, ...] = eqx.field(static=True)
    hayati: tuple[int, ...] = eqx.field(static=True, default=())
    name: str = eqx.field(static=True, default="")
    unit: str = eqx.field(static=True, default="m")

    @property
    def n_joints(self) -> int:
        """Number of joints ``n``."""
        return len(self.joint_types)

    # ---------------------------------------------------------------- kinematics
    def link_transforms(self, q: Float[Array, "... n"]) -> Float[Array, "... n 4 4"]:
        """The joints' factors, stacked: ``T_base_flange = mount @ prod_i factors[..., i] @ flange``
        (DH: link transforms; POE: ``exp(xi_i q_i)`` with ``flange = M``). All joints are built by
        one set of elementwise operations (small graphs, fast compilation)."""
        q = jnp.asarray(q)
        if self.convention == "poe":
            return _links.screw_exp(self.links, q)
        pris = np.array([k == "P" for k in self.joint_types])
        L = self.links
        th = L[:, 0] + jnp.where(pris, 0.0, q)
        d = L[:, 1] + jnp.where(pris, q, 0.0)
        a, al = jnp.broadcast_to(L[:, 2], th.shape), jnp.broadcast_to(L[:, 3], th.shape)
        if self.convention == "standard":
            T = _links.standard_dh_closed(th, d, a, al)
        else:
            T = _links.modified_dh_closed(th, d, a, al)
        if self.hayati:
            # Hayati's Ry(beta): after Rx(alpha) (standard) or between Rx(alpha) and Tx(a)
            # (modified; Rx Ry Tx Rz Tz = Rx Ry Rx^-1 . Rx Tx Rz Tz).
            beta = jnp.where(
                jnp.asarray(np.isin(np.arange(self.n_joints) + 1, self.hayati)), L[:, 4], 0.0
            )
            Ry = _links.rot_y(jnp.broadcast_to(beta, th.shape))
            if self.convention == "standard":
                T = T @ Ry
            else:
                Rx = _links.rot_x(al)
                T = Rx @ Ry @ jnp.swapaxes(Rx, -1, -2) @ T
        return T

    def forward(self, q: Float[Array, "... n"]) -> Float[Array, "... 4 4"]:
        """``T_base_flange`` for joints ``q`` (rad for revolute, length for prismatic), batched over
        leading dimensions; works under ``jit``/``vmap``/``grad``."""
        q = self._joints(q)
        # Eager calls run one compiled program; inside a transformation the chain is inlined.
        return _forward_impl(self, q) if _checks.is_traced(self, q) else _forward(self, q)

    def _joints(self, q):
        """``q`` as an array whose last axis holds the ``n`` joints (a static shape check, so it
        holds under jit too: a length-1 ``q`` once broadcast to every joint)."""
        q = jnp.asarray(q)
        if q.ndim == 0 or q.shape[-1] != self.n_joints:
            raise ValueError(
                f"q must end in the {self.n_joints} joints of {self.name or 'the model'}, got "
                f"shape {tuple(q.shape)}"
            )
        return q

    def jacobian(self, q: Float[Array, "... n"]) -> Float[Array, "... 6 n"]:
        """Geometric Jacobian in the base frame: rows ``[omega (3), v (3)]`` (docs/conventions.md
        order), ``v`` the velocity of the flange origin, so ``d p_flange = J[3:] dq`` and
        ``dR R^T = hat(J[:3] dq)``."""
        q = self._joints(q)
        return self._jacobian_impl(q) if _checks.is_traced(self, q) else _jacobian(self, q)

    def _jacobian_impl(self, q):
        def one(qi):
            T = self.forward(qi)
            dT = jax.jacfwd(self.forward)(qi)  # (4, 4, n)
            R = T[:3, :3]
            w = jnp.stack([so3.vee(dT[:3, :3, j] @ R.T) for j in range(self.n_joints)], -1)
            return jnp.concatenate([w, dT[:3, 3, :]], 0)

        flat = q.reshape(-1, self.n_joints)
        return jax.vmap(one)(flat).reshape(*q.shape[:-1], 6, self.n_joints)

    # ---------------------------------------------------------------- parameters
    @property
    def fields(self) -> tuple[str, ...]:
        """Names of a link row's parameters."""
        return POE_FIELDS if self.convention == "poe" else DH_FIELDS

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of the error vector's entries, joint-major, 1-based: ``theta_offset1, d1, ...``
        (DH) or ``xi1.rx, ...`` (POE: a right perturbation of joint screw 1)."""
        if self.convention == "poe":
            return tuple(f"xi{i + 1}.{f}" for i in range(self.n_joints) for f in POE_FIELDS)
        return tuple(f"{f}{i + 1}" for i in range(self.n_joints) for f in DH_FIELDS)

    @property
    def n_parameters(self) -> int:
        """Length of the error vector (``5 n`` for DH, ``6 n`` for POE)."""
        return len(self.parameter_names)

    def parameter_is_angle(self) -> np.ndarray:
        """Boolean ``(P,)``: the error-vector entry is an angle (rad) rather than a length."""
        fields = [
            nm.split(".")[-1] if "." in nm else nm.rstrip("0123456789")
            for nm in self.parameter_names
        ]
        return np.array([f in _ANGLE_FIELDS for f in fields])

    def perturb(self, delta: Float[Array, " P"]) -> KinematicModel:
        """The model with the error vector ``delta`` applied: DH rows get ``links + delta``; POE
        screws get ``xi_i <- Ad(exp(delta_i)) xi_i`` (the joint axis moved rigidly, still a proper
        screw). ``delta`` is ordered as :attr:`parameter_names`."""
        delta = jnp.asarray(delta).reshape(self.n_joints, -1)
        if self.convention == "poe":
            xi = jnp.einsum("nij,nj->ni", se3.adjoint(se3.exp(delta)), self.links)
            return eqx.tree_at(lambda m: m.links, self, xi)
        return eqx.tree_at(lambda m: m.links, self, self.links + delta.astype(self.links.dtype))

    def nominal_dh(self) -> dict[str, Array]:
        """DH columns ``{"theta_offset", "d", "a", "alpha", "beta"}`` (each ``(n,)``)."""
        if self.convention == "poe":
            raise ValueError("nominal_dh: a POE model has no DH table")
        return {f: self.links[:, k] for k, f in enumerate(DH_FIELDS)}

    def to_poe(self) -> KinematicModel:
        """The same chain as a POE model (screws from the zero configuration), exactly equal in
        forward kinematics."""
        if self.convention == "poe":
            return self
        n = self.n_joints
        factors = self.link_transforms(jnp.zeros(n))
        T = self.mount
        screws = []
        for i, kind in enumerate(self.joint_types):
            # Joint i moves about/along z of the frame before its Rz/Tz (standard) or of the frame
            # after Rx Ry Tx (modified): the frame in which its motion is a pure z screw.
            L = factors[i]
            if self.convention == "standard":
                F = T
            else:
                th, d = self.links[i, 0], self.links[i, 1]
                F = T @ L @ se3.inverse(_links.rot_z(th) @ _links.trans_z(d))
            z, p = F[:3, 2], F[:3, 3]
            screws.append(
                jnp.concatenate([z, -jnp.cross(z, p)])
                if kind == "R"
                else jnp.concatenate([jnp.zeros(3), z])
            )
            T = T @ L
        M = T @ self.flange
        return KinematicModel(
            jnp.stack(screws),
            jnp.eye(4),
            M,
            self.lower,
            self.upper,
            "poe",
            self.joint_types,
            (),
            self.name,
            self.unit,
        )

    def scaled(self, factor: float, unit: str) -> KinematicModel:
        """The model with every length multiplied by ``factor`` and labelled ``unit``."""
        s = float(factor)
        mount = self.mount.at[:3, 3].multiply(s)
        flange = self.flange.at[:3, 3].multiply(s)
        pris = jnp.array([k == "P" for k in self.joint_types])
        if self.convention == "poe":
            # A revolute screw's v = -omega x p is a length; a prismatic one's v is a direction.
            links = self.links.at[:, 3:].multiply(jnp.where(pris, 1.0, s)[:, None])
        else:
            links = self.links.at[:, 1:3].multiply(s)
        lower = jnp.where(pris, self.lower * s, self.lower)
        upper = jnp.where(pris, self.upper * s, self.upper)
        return KinematicModel(
            links,
            mount,
            flange,
            lower,
            upper,
            self.convention,
            self.joint_types,
            self.hayati,
            self.name,
            unit,
        )


def _forward_impl(model: KinematicModel, q: Array) -> Array:
    factors = model.link_transforms(q)
    T = model.mount @ factors[..., 0, :, :]
    for i in range(1, model.n_joints):
        T = T @ factors[..., i, :, :]
    return T @ model.flange


_forward = eqx.filter_jit(_forward_impl)  # one compiled program per model structure and shape


@eqx.filter_jit
def _jacobian(model: KinematicModel, q: Array) -> Array:
    return model._jacobian_impl(q)


def from_dh(
    a,
    alpha,
    d,
    theta_offset,
    convention: str = "standard",
    *,
    joint_types: str | tuple[str, ...] | None = None,
    beta=None,
    hayati: tuple[int, ...] = (),
    lower=None,
    upper=None,
    mount=None,
    flange=None,
    name: str = "",
    unit: str = "m",
) -> KinematicModel:
    """A DH model from its table (arrays ``(n,)``; angles in rad, lengths in ``unit``).

    ``convention="standard"``: link ``i`` is ``Rz(theta_i + q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``;
    ``"modified"`` (Craig): ``Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i + q_i) Tz(d_i)`` with row ``i``
    of ``a``/``alpha`` holding Craig's ``a_{i-1}``/``alpha_{i-1}`` (the layout of Franka's table).
    ``hayati``: 1-based joints whose link gets Hayati's ``Ry(beta)`` and whose ``d`` is then not
    identified (use it where consecutive axes are nearly parallel). ``joint_types``: ``"R"``/``"P"``
    per joint (default all revolute; a prismatic joint adds ``q`` to ``d``). ``mount``/``flange``:
    fixed ``(4, 4)`` transforms before the first and after the last link (identity by default).
    """
    if convention not in ("standard", "modified"):
        raise ValueError(
            f"from_dh: convention must be 'standard' or 'modified', got {convention!r}"
        )
    cols = []
    for nm, v in (("theta_offset", theta_offset), ("d", d), ("a", a), ("alpha", alpha)):
        arr = np.asarray(v, dtype=np.float64)
        if arr.ndim != 1:
            raise ValueError(f"from_dh: {nm} must be a 1-D array (n,), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"from_dh: {nm} contains NaN or infinity")
        cols.append(arr)
    n = cols[0].size
    if any(c.size != n for c in cols):
        raise ValueError(
            f"from_dh: a, alpha, d, theta_offset must have the same length, got "
            f"{[c.size for c in cols]}"
        )
    if n == 0:
        raise ValueError("from_dh: the table has no joints")
    b = np.zeros(n) if beta is None else np.asarray(beta, dtype=np.float64).reshape(n)
    jt = tuple("R" * n) if joint_types is None else tuple(joint_types)
    if len(jt) != n or any(k not in ("R", "P") for k in jt):
        raise ValueError(
            f"from_dh: joint_types must be {n} letters 'R' or 'P', got {joint_types!r}"
        )
    hayati = tuple(sorted(int(j) for j in hayati))
    if any(j < 1 or j > n for j in hayati):
        raise ValueError(f"from_dh: hayati joints are 1-based in 1..{n}, got {hayati}")
    links = jnp.asarray(np.stack([*cols, b], -1))
    lo = np.full(n, -np.inf) if lower is None else np.asarray(lower, dtype=np.float64).reshape(n)
    hi = np.full(n, np.inf) if upper is None else np.asarray(upper, dtype=np.float64).reshape(n)
    if np.any(lo > hi):
        raise ValueError("from_dh: lower joint limits above upper ones")
    eye = np.eye(4)
    return KinematicModel(
        links,
        jnp.asarray(eye if mount is None else mount, dtype=jnp.float64),
        jnp.asarray(eye if flange is None else flange, dtype=jnp.float64),
        jnp.asarray(lo),
        jnp.asarray(hi),
        convention,
        jt,
        hayati,
        name,
        unit,
    )


def parallel_joints(model: KinematicModel, tol_rad: float = 1e-3) -> tuple[int, ...]:
    """1-based joints whose link joins (nearly) parallel consecutive axes (``|sin alpha| < tol``),
    where plain DH is ill-conditioned and Hayati's ``beta`` should be used."""
    if model.convention == "poe":
        return ()
    alpha = np.asarray(model.links[:, 3])
    idx = np.nonzero(np.abs(np.sin(alpha)) < tol_rad)[0]
    if model.convention == "standard":
        # Link i (alpha_i) joins axes z_{i-1} and z_i; the last link's alpha joins the flange only.
        return tuple(int(i) + 1 for i in idx if i < model.n_joints - 1)
    # Modified: row i's alpha_{i-1} joins axes i-1 and i; row 1 joins the base z.
    return tuple(int(i) + 1 for i in idx if i > 0)


def with_hayati(model: KinematicModel, joints: tuple[int, ...] | None = None) -> KinematicModel:
    """The model with Hayati's ``beta`` on ``joints`` (default: :func:`parallel_joints`)."""
    if model.convention == "poe":
        raise ValueError("with_hayati: a POE model needs no Hayati parameters")
    joints = parallel_joints(model) if joints is None else tuple(sorted(int(j) for j in joints))
    return KinematicModel(
        model.links,
        model.mount,
        model.flange,
        model.lower,
        model.upper,
        model.convention,
        model.joint_types,
        joints,
        model.name,
        model.unit,
    )
