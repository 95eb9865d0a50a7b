"""Research workflows: Monte-Carlo sweeps (incl. sharding over 2 host devices), sensitivities vs
finite differences, D-optimal design, and the arm/noise simulators they run on."""

import itertools
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.lie import se3

N_POINTS = 12
FIDUCIALS = 0.1 * jax.random.normal(jax.random.PRNGKey(11), (N_POINTS, 3))  # m


def registration_problem(key, sigma):
    """Paired-point registration: a random pose and noisy images of fixed fiducials."""
    k_T, k_n = jax.random.split(key)
    T = se3.random(k_T, (), translation_scale=0.5)
    Q = se3.apply(T, FIDUCIALS) + sigma * jax.random.normal(k_n, (N_POINTS, 3))
    return (FIDUCIALS, Q), T


def residual(x, data):
    P, Q = data
    return se3.apply(x["T"].T, P) - Q


def solve(data):
    return jc.least_squares(residual, {"T": jc.Pose(jnp.eye(4))}, data)


def extract(sol):
    return sol.x["T"], sol.std, sol.status_code


@pytest.fixture(scope="module")
def sweep():
    return jc.study.monte_carlo(
        registration_problem,
        [0.001, 0.004],
        600,
        jax.random.PRNGKey(0),
        solve,
        extract=extract,
        chunk_size=64,
    )


def test_monte_carlo_shapes_errors_and_coverage(sweep):
    assert sweep.tangent_error.shape == (2, 600, 6) and sweep.status.shape == (2, 600)
    assert np.all(sweep.ok())
    # Errors scale with the noise (linear problem: 4x noise, ~4x error).
    ratio = np.median(np.asarray(sweep.translation_error[1])) / np.median(
        np.asarray(sweep.translation_error[0])
    )
    assert 3.4 < ratio < 4.6
    cov = sweep.coverage()
    assert np.all((cov > 0.60) & (cov < 0.76)), cov
    assert np.all((sweep.std_ratio() > 0.85) & (sweep.std_ratio() < 1.18))
    assert "coverage" in sweep.table(unit="m")


def test_monte_carlo_matches_a_python_loop(sweep):
    keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(0), 1), 600)
    for i in (0, 63, 64, 599):  # both sides of a chunk boundary, and the padded last chunk
        data, T_true = registration_problem(keys[i], 0.004)
        sol = solve(data)
        np.testing.assert_allclose(
            sweep.tangent_error[1, i], se3.local(T_true, sol.x["T"]), atol=1e-12
        )
        np.testing.assert_allclose(sweep.std[1, i], sol.std, rtol=1e-9)


def test_monte_carlo_compares_solvers_on_identical_problems():
    gn = lambda d: jc.least_squares(residual, {"T": jc.Pose(jnp.eye(4))}, d, method="gn")  # noqa: E731
    out = jc.study.monte_carlo(
        registration_problem,
        [0.002],
        32,
        jax.random.PRNGKey(5),
        {"lm": solve, "gn": gn},
        extract=extract,
    )
    assert set(out) == {"lm", "gn"}
    np.testing.assert_allclose(out["lm"].tangent_error, out["gn"].tangent_error, atol=1e-9)


def test_monte_carlo_runs_a_quick_tier_then_compiles_the_optimised_one(monkeypatch):
    from jaxcal import _compile
    from jaxcal.study import _monte_carlo

    monkeypatch.setattr(_compile, "QUICK_SWEEP_PROBLEMS", 100)
    monkeypatch.setattr(_compile, "QUICK_SWEEP_TOTAL", 150)
    programs = _monte_carlo._programs(registration_problem, (("", solve),), extract)

    def run(n, **kw):
        out = jc.study.monte_carlo(
            registration_problem,
            [0.002],
            n,
            jax.random.PRNGKey(9),
            solve,
            extract=extract,
            chunk_size=16,
            **kw,
        )
        return out, sorted(t for spec, t in programs.compiled if spec[0][0] == 16)

    quick, tiers = run(48)
    assert tiers == [0]
    again, tiers = run(48)  # 96 problems through the quick tier: it runs again
    assert tiers == [0]
    np.testing.assert_array_equal(again.tangent_error, quick.tangent_error)
    upgraded, tiers = run(64)  # 160 > 150: the optimised program
    assert tiers == [0, 1]
    # The same problems (the same key): the two programs agree to rounding.
    np.testing.assert_allclose(upgraded.tangent_error[:, :48], quick.tangent_error, atol=1e-12)
    np.testing.assert_allclose(upgraded.std[:, :48], quick.std, rtol=1e-9)
    # Once compiled, the optimised program serves every sweep (the quick tier's count stays);
    # optimize=False asks for the quick one.
    count = lambda: {spec[0][0]: n for spec, n in programs.quick_problems.items()}[16]  # noqa: E731
    assert count() == 96
    _, tiers = run(32)
    assert tiers == [0, 1] and count() == 96
    forced, _ = run(48, optimize=False)
    assert count() == 144
    np.testing.assert_array_equal(forced.tangent_error, quick.tangent_error)
    # A sweep larger than QUICK_SWEEP_PROBLEMS compiles the optimised program at once.
    programs.compiled.clear(), programs.quick_problems.clear()
    _, tiers = run(112)
    assert tiers == [1]


SHARD_SCRIPT = r"""
import json, jax, numpy as np, sys
sys.path.insert(0, "tests")
import jaxcal as jc
from test_study import registration_problem, solve, extract
s = jc.study.monte_carlo(registration_problem, [0.003], 64, jax.random.PRNGKey(7), solve,
                         extract=extract, chunk_size=64)
err = np.asarray(s.tangent_error).tolist()
print(json.dumps({"devices": jax.local_device_count(), "err": err}))
"""


def test_monte_carlo_shards_over_two_host_devices():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    # The suite's XLA flags kept (make test's quick-compiling ones), two host devices added.
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, "-c", SHARD_SCRIPT],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["devices"] == 2
    ref = jc.study.monte_carlo(
        registration_problem,
        [0.003],
        64,
        jax.random.PRNGKey(7),
        solve,
        extract=extract,
        chunk_size=64,
    )
    # Each device's half-batch stops iterating on its own, so answers agree to the LM tolerance.
    np.testing.assert_allclose(np.asarray(got["err"]), ref.tangent_error, atol=1e-8)


def test_plot_sweep_writes_png(sweep, tmp_path):
    path = jc.study.plot_sweep(
        {"lm": sweep}, tmp_path / "sweep.png", unit="m", title="registration"
    )
    with open(path, "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_sensitivity_matches_finite_differences():
    data, _ = registration_problem(jax.random.PRNGKey(3), 0.002)
    P, Q = data
    solve_Q = jax.jit(lambda Q: solve((P, Q)))
    pick = lambda sol: sol.x["T"]  # noqa: E731
    J = jc.study.sensitivity(solve_Q, Q, attr=pick)
    assert J.shape == (6, N_POINTS, 3)
    direction = jax.random.normal(jax.random.PRNGKey(4), Q.shape)
    ad, fd = jc.study.check_sensitivity(solve_Q, Q, direction, eps=1e-5, attr=pick)
    np.testing.assert_allclose(ad, fd, rtol=1e-5, atol=1e-10)
    np.testing.assert_allclose(np.einsum("kij,ij->k", J, direction), ad, rtol=1e-9, atol=1e-12)
    # Moving every measured point by the same vector moves only the translation, one to one.
    shift = jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0]), Q.shape)
    ad = np.einsum("kij,ij->k", J, shift)
    R = np.asarray(solve_Q(Q).x["T"][:3, :3])
    np.testing.assert_allclose(ad[:3], 0.0, atol=1e-9)
    np.testing.assert_allclose(
        ad[3:], R.T @ [1.0, 0.0, 0.0], atol=1e-9
    )  # tangent is in the pose's frame


def test_select_poses_is_d_optimal_on_a_brute_force_problem():
    J = (
        jax.random.normal(jax.random.PRNGKey(8), (10, 2, 4))
        * jnp.linspace(0.2, 2.0, 10)[:, None, None]
    )
    sel = jc.study.select_poses(J, 3)
    info = np.asarray(jnp.einsum("nip,niq->npq", J, J))

    def logdet(idx):
        return np.linalg.slogdet(info[list(idx)].sum(0))[1]

    all_sets = sorted(logdet(c) for c in itertools.combinations(range(10), 3))
    assert len(set(sel.indices.tolist())) == 3
    assert logdet(sel.indices) >= all_sets[int(0.97 * len(all_sets))]
    np.testing.assert_allclose(sel.log_det, logdet(sel.indices), rtol=1e-6)
    with pytest.raises(ValueError, match="k must be"):
        jc.study.select_poses(J, 11)


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        ((6,), {"ridge": -1.0}, "ridge must be positive"),
        ((6,), {"ridge": float("nan")}, "ridge must be positive"),
        ((6,), {"required": (2, 2)}, "duplicate"),
        ((6,), {"required": (-1,)}, r"in \[0, 14\]"),
        ((2,), {"required": (0, 1, 2, 3)}, "4 required indices but k = 2"),
        ((2.5,), {}, "k must be an integer"),
    ],
)
def test_select_poses_refuses_bad_arguments(args, kwargs, match):
    J = np.random.RandomState(0).normal(size=(15, 6, 12))
    with pytest.raises((ValueError, TypeError), match=match):
        jc.study.select_poses(J, *args, **kwargs)


def test_select_poses_refuses_uninformative_candidates():
    with pytest.raises(ValueError, match="no candidate adds information"):
        jc.study.select_poses(np.zeros((10, 6, 12)), 3)


def test_refine_design_reaches_the_closed_form_optimum():
    # One measurement of direction (cos a, sin a) per pose: two poses are D-optimal when orthogonal.
    jac = lambda a: jnp.stack([jnp.cos(a), jnp.sin(a)], -1)  # noqa: E731  (1,) -> (1, 2)
    params, start, end = jc.study.refine_design(jnp.array([[0.1], [0.3]]), jac, 0.0, np.pi)
    assert end > start
    np.testing.assert_allclose(abs(float(params[1, 0] - params[0, 0])), np.pi / 2, atol=1e-4)
    np.testing.assert_allclose(end, 0.0, atol=1e-6)  # det = sin^2(pi/2) = 1
    assert np.all((np.asarray(params) >= 0.0) & (np.asarray(params) <= np.pi))


def test_refine_design_checks_its_box_and_start():
    jac = lambda a: jnp.stack([jnp.cos(a), jnp.sin(a)], -1)  # noqa: E731
    p0 = np.array([[0.1], [0.3]])
    with pytest.raises(ValueError, match="refine_design: need lower <= upper"):
        jc.study.refine_design(p0, jac, 3.0, -3.0)
    with pytest.raises(
        ValueError, match="refine_design: lower of shape \\(3,\\) does not broadcast"
    ):
        jc.study.refine_design(p0, jac, [0.0, 0.0, 0.0], 3.0)
    with pytest.raises(ValueError, match="refine_design: params0: contains NaN"):
        jc.study.refine_design(p0 * np.nan, jac, 0.0, 3.0)


def test_hand_eye_pose_jacobians_checks_its_inputs():
    G, I4 = np.tile(np.eye(4), (3, 1, 1)), np.eye(4)
    f = jc.study.hand_eye_pose_jacobians
    with pytest.raises(ValueError, match="T_base_gripper: contains NaN"):
        f(np.full((3, 4, 4), np.nan), I4, I4, 0.002, 0.5)
    with pytest.raises(ValueError, match=r"X must be one \(4, 4\) pose"):
        f(G, G, I4, 0.002, 0.5)
    with pytest.raises(ValueError, match="rotation_sigma must be positive"):
        f(G, I4, I4, 0.0, 0.5)


def test_monte_carlo_refuses_bad_arguments_before_compiling():
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="noise_levels is empty"):
        jc.study.monte_carlo(registration_problem, [], 2, key, solve, extract=extract)
    with pytest.raises(TypeError, match="n_trials must be an integer"):
        jc.study.monte_carlo(registration_problem, [0.1], 2.5, key, solve, extract=extract)
    with pytest.raises(TypeError, match="key must be a jax.random key"):
        jc.study.monte_carlo(registration_problem, [0.1], 2, 0, solve, extract=extract)


def _dh_numpy(dh, q):
    T = np.eye(4)
    for (th0, d, a, al), qi in zip(np.asarray(dh), q, strict=False):
        th = th0 + qi
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        Rz = np.array([[ct, -st, 0, 0], [st, ct, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        Tz = np.eye(4)
        Tz[2, 3] = d
        Tx = np.eye(4)
        Tx[0, 3] = a
        Rx = np.array([[1, 0, 0, 0], [0, ca, -sa, 0], [0, sa, ca, 0], [0, 0, 0, 1]])
        T = T @ Rz @ Tz @ Tx @ Rx
    return T


def test_serial_arm_forward_kinematics():
    arm = jc.sim.ur5()
    # UR5 zero configuration: flange at (a2 + a3, -(d4 + d6), d1 - d5).
    np.testing.assert_allclose(
        arm.forward(jnp.zeros(6))[:3, 3], [-0.81725, -0.19145, 0.089159 - 0.09465], atol=1e-12
    )
    q = jc.sim.random_joint_configurations(jax.random.PRNGKey(1), arm, 5)
    T = arm.forward(q)
    for i in range(5):
        np.testing.assert_allclose(T[i], _dh_numpy(arm.dh, np.asarray(q[i])), atol=1e-12)
    real = arm.with_errors(jax.random.PRNGKey(2), length_sigma=1e-4)
    d = np.asarray(se3.distance(real.forward(q), T)[1])
    assert np.all(d > 0) and np.all(d < 5e-3)


def test_latin_hypercube_strata_and_noise_statistics():
    n = 50
    lhs = jax.jit(jc.sim.latin_hypercube, static_argnums=1)
    x = np.asarray(
        lhs(jax.random.PRNGKey(3), n, jnp.array([0.0, -1.0, 10.0]), jnp.array([1.0, 1.0, 20.0]))
    )
    for j, (lo, hi) in enumerate([(0, 1), (-1, 1), (10, 20)]):
        strata = np.floor((x[:, j] - lo) / (hi - lo) * n).astype(int)
        assert sorted(strata.tolist()) == list(range(n))  # exactly one sample per stratum
    T = jnp.broadcast_to(se3.exp(jnp.array([0.3, 0.2, 0.1, 1.0, 2.0, 3.0])), (4000, 4, 4))
    noisy = jax.jit(jc.sim.tracker_noise)(jax.random.PRNGKey(4), T, 0.1, 0.3, 0.002)
    e = np.asarray(jax.jit(se3.local)(T, noisy))
    np.testing.assert_allclose(e[:, :3].std(0), 0.002, rtol=0.06)
    dt = np.asarray(noisy[:, :3, 3] - T[:, :3, 3])
    np.testing.assert_allclose(dt.std(0), [0.1, 0.1, 0.3], rtol=0.06)
    P = jax.jit(jc.sim.random_poses_in_box, static_argnums=1)(
        jax.random.PRNGKey(5), 100, jnp.array([0.5, 0.0, 0.3]), jnp.array([0.1, 0.2, 0.05]), 0.4
    )
    assert np.all(
        np.abs(np.asarray(P[:, :3, 3]) - [0.5, 0.0, 0.3]) <= np.array([0.1, 0.2, 0.05]) + 1e-12
    )
    assert np.all(np.asarray(se3.distance(se3.identity(), P)[0]) <= 0.4 + 1e-12)


def test_hand_eye_design_information_matches_the_solver_covariance():
    # Two independent computations of the same Fisher information: the design's jacfwd of the pose
    # residual at the truth, and hand_eye's closed-form Jacobian at its estimate (known noise).
    sr, st = np.radians(0.05), 0.2
    prob = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(21), n_poses=10, rotation_noise=sr, translation_noise=st, scale=1000.0
    )
    J = jc.study.hand_eye_pose_jacobians(prob.T_base_gripper_true, prob.X, prob.Y, sr, st)
    assert J.shape == (10, 6, 12)
    M = np.asarray(jnp.einsum("nip,niq->pq", J, J))
    cov_X = np.linalg.inv(M)[:6, :6]  # marginal of X
    r = jc.hand_eye(prob.T_base_gripper, prob.T_cam_target, noise=(sr, st))
    np.testing.assert_allclose(
        np.sqrt(np.diag(np.asarray(r.covariance))), np.sqrt(np.diag(cov_X)), rtol=0.02
    )
    sel = jc.study.select_poses(J, 4)
    assert len(set(sel.indices.tolist())) == 4 and np.isfinite(sel.log_det)
