"""Kinematic models against an independent numpy implementation, URDF round trip, Jacobian vs
finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal import kinematics

RNG = np.random.default_rng(0)


# ---------------------------------------------------------------- independent numpy kinematics
def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _tr(x, y, z):
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def np_forward(table, q, convention, types=None, hayati=(), mount=None, flange=None):
    """Product of elementary transforms, one joint at a time (no shared code with jaxcal)."""
    th, d, a, al, be = (
        np.asarray(table[k], float) for k in ("theta_offset", "d", "a", "alpha", "beta")
    )
    T = np.eye(4) if mount is None else np.asarray(mount)
    for i in range(len(th)):
        pris = types is not None and types[i] == "P"
        t, dd = th[i] + (0 if pris else q[i]), d[i] + (q[i] if pris else 0)
        b = be[i] if (i + 1) in hayati else 0.0
        if convention == "standard":
            T = T @ _rz(t) @ _tr(0, 0, dd) @ _tr(a[i], 0, 0) @ _rx(al[i]) @ _ry(b)
        else:
            T = T @ _rx(al[i]) @ _ry(b) @ _tr(a[i], 0, 0) @ _rz(t) @ _tr(0, 0, dd)
    return T if flange is None else T @ np.asarray(flange)


def _table(m):
    return {k: np.asarray(v) for k, v in m.nominal_dh().items()}


@pytest.mark.parametrize("name", kinematics.ROBOTS)
def test_presets_match_numpy_dh(name):
    m = kinematics.robot(name)
    q = RNG.uniform(-2, 2, (5, m.n_joints))
    got = np.asarray(m.forward(q))
    for i in range(5):
        want = np_forward(_table(m), q[i], m.convention, flange=np.asarray(m.flange))
        np.testing.assert_allclose(got[i], want, atol=1e-12)
    # POE form of the same chain, and millimetres.
    np.testing.assert_allclose(np.asarray(m.to_poe().forward(q)), got, atol=1e-12)
    mm = np.asarray(kinematics.robot(name, unit="mm").forward(q))
    np.testing.assert_allclose(mm[:, :3, 3], 1000 * got[:, :3, 3], atol=1e-9)
    np.testing.assert_allclose(mm[:, :3, :3], got[:, :3, :3], atol=1e-12)


def test_published_values_spot_checks():
    # UR5e at zero: x = a2 + a3, y = -(d4 + d6) ... from UR's table (flange frame origin).
    T = np.asarray(kinematics.robot("ur5e").forward(jnp.zeros(6)))
    np.testing.assert_allclose(
        T[:3, 3], [-0.425 - 0.3922, -(0.1333 + 0.0996), 0.1625 - 0.0997], atol=1e-12
    )
    # Panda at zero: flange at x = 0.088, z = 0.333 + 0.316 + 0.384 - 0.107 (Franka's table).
    T = np.asarray(kinematics.robot("panda").forward(jnp.zeros(7)))
    np.testing.assert_allclose(T[:3, 3], [0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107], atol=1e-12)


def test_hayati_and_prismatic_match_numpy():
    tab = dict(
        a=[0.1, 0.3, 0.2, 0.05],
        alpha=[np.pi / 2, 0.0, 0.3, -0.4],
        d=[0.2, 0.0, 0.1, 0.05],
        theta_offset=[0.1, -0.2, 0.3, 0.0],
        beta=[0.0, 0.01, 0.0, 0.02],
    )
    q = RNG.uniform(-1, 1, (4, 4))
    for conv in ("standard", "modified"):
        m = kinematics.from_dh(**tab, convention=conv, joint_types="RRPR", hayati=(2, 4))
        got = np.asarray(m.forward(q))
        for i in range(4):
            want = np_forward(tab, q[i], conv, types="RRPR", hayati=(2, 4))
            np.testing.assert_allclose(got[i], want, atol=1e-12)
        np.testing.assert_allclose(np.asarray(m.to_poe().forward(q)), got, atol=1e-12)


def test_parallel_joints_and_hayati_preset():
    assert kinematics.parallel_joints(kinematics.robot("ur5e")) == (2, 3)
    assert kinematics.parallel_joints(kinematics.robot("puma560")) == (2,)
    assert kinematics.robot("ur5e", hayati=True).hayati == (2, 3)


# ------------------------------------------------------------------------------------- URDF
def _rpy_of(R):
    pitch = -np.arcsin(np.clip(R[2, 0], -1, 1))
    return np.arctan2(R[2, 1], R[2, 2]), pitch, np.arctan2(R[1, 0], R[0, 0])


def _urdf_from_dh(m, prismatic=()):
    """Write a URDF of a DH model: joint i's origin is the fixed part between joint i-1's motion and
    joint i's (computed here with the numpy transforms above)."""
    tab = _table(m)
    n = m.n_joints
    std = m.convention == "standard"
    parts = [np.asarray(m.mount)]  # fixed transform before each joint's motion, then the flange
    for i in range(n):
        if std:
            pre = _rz(tab["theta_offset"][i])
            post = _tr(0, 0, tab["d"][i]) @ _tr(tab["a"][i], 0, 0) @ _rx(tab["alpha"][i])
        else:
            pre = _rx(tab["alpha"][i]) @ _tr(tab["a"][i], 0, 0) @ _rz(tab["theta_offset"][i])
            post = _tr(0, 0, tab["d"][i])
        parts[-1] = parts[-1] @ pre
        parts.append(post)
    parts[-1] = parts[-1] @ np.asarray(m.flange)
    xml = ['<robot name="test">'] + [f'<link name="l{i}"/>' for i in range(n + 2)]
    for i in range(n + 1):
        T = parts[i]
        r, p, y = _rpy_of(T[:3, :3])
        kind = "fixed" if i == n else ("prismatic" if (i + 1) in prismatic else "revolute")
        xml.append(
            f'<joint name="j{i}" type="{kind}"><parent link="l{i}"/><child link="l{i + 1}"/>'
            f'<origin xyz="{float(T[0, 3])!r} {float(T[1, 3])!r} {float(T[2, 3])!r}" '
            f'rpy="{float(r)!r} {float(p)!r} {float(y)!r}"/>'
            '<axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>'
        )
    xml.append("</robot>")
    return "\n".join(xml)


@pytest.mark.parametrize("name", ["ur5e", "panda", "puma560"])
def test_urdf_of_preset_equals_dh(tmp_path, name):
    m = kinematics.robot(name)
    path = tmp_path / f"{name}.urdf"
    path.write_text(_urdf_from_dh(m))
    u = kinematics.from_urdf(str(path), "l0", f"l{m.n_joints + 1}")
    q = RNG.uniform(-2, 2, (6, m.n_joints))
    np.testing.assert_allclose(np.asarray(u.forward(q)), np.asarray(m.forward(q)), atol=1e-12)
    np.testing.assert_allclose(np.asarray(u.lower), -3.0)
    # Default base/tip (root and only leaf) and millimetres.
    u2 = kinematics.from_urdf(path.read_text(), unit="mm")
    np.testing.assert_allclose(
        np.asarray(u2.forward(q))[:, :3, 3], 1000 * np.asarray(m.forward(q))[:, :3, 3], atol=1e-9
    )


def test_urdf_prismatic():
    tab = dict(
        a=[0.1, 0.3, 0.2],
        alpha=[np.pi / 2, 0.2, 0.0],
        d=[0.2, 0.1, 0.1],
        theta_offset=[0.1, -0.2, 0.3],
    )
    m = kinematics.from_dh(**tab, joint_types="RPR")
    u = kinematics.from_urdf(_urdf_from_dh(m, prismatic=(2,)))
    q = RNG.uniform(-1, 1, (5, 3))
    np.testing.assert_allclose(np.asarray(u.forward(q)), np.asarray(m.forward(q)), atol=1e-12)
    assert u.joint_types == ("R", "P", "R")


def test_urdf_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        kinematics.from_urdf(str(tmp_path / "missing.urdf"))
    bad = (
        '<robot name="x"><link name="a"/><link name="b"/><joint name="j" type="floating">'
        '<parent link="a"/><child link="b"/></joint></robot>'
    )
    with pytest.raises(ValueError, match="floating"):
        kinematics.from_urdf(bad)
    with pytest.raises(ValueError, match="not a link"):
        kinematics.from_urdf(bad.replace("floating", "revolute"), tip_link="c")


# --------------------------------------------------------------------------------- Jacobian
@pytest.mark.parametrize("name", ["ur5e", "panda"])
def test_geometric_jacobian_vs_finite_differences(name):
    m = kinematics.robot(name)
    q = RNG.uniform(-1.5, 1.5, m.n_joints)
    J = np.asarray(m.jacobian(q))
    h = 1e-6
    tab = _table(m)
    for j in range(m.n_joints):
        e = np.zeros(m.n_joints)
        e[j] = h
        Tp = np_forward(tab, q + e, m.convention, flange=np.asarray(m.flange))
        Tm = np_forward(tab, q - e, m.convention, flange=np.asarray(m.flange))
        dR = (Tp[:3, :3] - Tm[:3, :3]) / (2 * h)
        W = dR @ np_forward(tab, q, m.convention, flange=np.asarray(m.flange))[:3, :3].T
        w = np.array([W[2, 1], W[0, 2], W[1, 0]])
        v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        np.testing.assert_allclose(J[:3, j], w, atol=1e-8)
        np.testing.assert_allclose(J[3:, j], v, atol=1e-8)


def test_jit_vmap_grad_over_robots():
    m = kinematics.robot("ur5e")
    q = jnp.asarray(RNG.uniform(-1, 1, (3, 6)))
    deltas = jnp.asarray(RNG.normal(0, 1e-3, (4, m.n_parameters)))
    batched = jax.jit(jax.vmap(lambda d: m.perturb(d).forward(q)))(deltas)
    for k in range(4):
        np.testing.assert_allclose(
            np.asarray(batched[k]), np.asarray(m.perturb(deltas[k]).forward(q)), atol=1e-14
        )
    # Gradient of the flange x w.r.t. a2 is cos(q1 + ...) path: compare with central differences.
    i_a2 = m.parameter_names.index("a2")

    def f(t):
        return m.perturb(jnp.zeros(m.n_parameters).at[i_a2].set(t)).forward(q[0])[0, 3]

    g = jax.grad(f)(0.0)
    fd = (f(1e-6) - f(-1e-6)) / 2e-6
    np.testing.assert_allclose(g, fd, atol=1e-8)


def test_bad_tables():
    with pytest.raises(ValueError, match="same length"):
        kinematics.from_dh([0, 1], [0, 0, 0], [0, 0], [0, 0])
    with pytest.raises(ValueError, match="convention"):
        kinematics.from_dh([0], [0], [0], [0], convention="craig")
    with pytest.raises(ValueError, match="unknown robot"):
        kinematics.robot("abb")
    with pytest.raises(ValueError, match="unit"):
        kinematics.robot("ur5e", unit="inch")
    assert jc.kinematics.robot("ur5e").n_parameters == 30


def test_joint_vectors_of_the_wrong_length_are_refused():
    # A length-1 q once broadcast to every joint (forward([0.5]) == forward(full(6, 0.5))).
    for model in (kinematics.robot("ur5e"), kinematics.robot("ur5e").to_poe()):
        for q in ([0.5], np.zeros((4, 1)), np.zeros(5), np.zeros((3, 7)), 0.5):
            with pytest.raises(ValueError, match="q must end in the 6 joints"):
                model.forward(q)
        with pytest.raises(ValueError, match="q must end in the 6 joints"):
            model.jacobian(np.zeros(5))
