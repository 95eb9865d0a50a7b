"""The manifold least-squares driver on a problem with known truth: a rigid pose from 3-D point
pairs (``q_i = T p_i + noise``), plus a mixed pose + vector problem."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.lie import se3, so3
from jaxcal.solve import status

SIGMA = 0.01
N_POINTS = 25
T_TRUE = se3.exp(jnp.array([0.4, -1.1, 0.7, 0.3, -0.2, 0.5]))
POINTS = jax.random.normal(jax.random.PRNGKey(1), (N_POINTS, 3))


def point_residual(x, data):
    P, Q = data
    return se3.apply(x["T"].T, P) - Q  # (n, 3): one block per point


def measure(key, n_trials=None):
    shape = (N_POINTS, 3) if n_trials is None else (n_trials, N_POINTS, 3)
    return se3.apply(T_TRUE, POINTS) + SIGMA * jax.random.normal(key, shape)


def solve_points(Q, method="lm", **kw):
    return jc.least_squares(
        point_residual, {"T": jc.Pose(jnp.eye(4))}, (POINTS, Q), method=method, **kw
    )


# Compiled once for the whole module.
batched = jax.jit(jax.vmap(solve_points))


@pytest.fixture(scope="module")
def monte_carlo():
    Qs = measure(jax.random.PRNGKey(2), 600)
    return Qs, batched(Qs)


def test_recovers_truth_noise_free_from_far_start():
    Q = se3.apply(T_TRUE, POINTS)
    sol = solve_points(Q)
    assert sol.status == "ok"
    np.testing.assert_allclose(sol.x["T"], T_TRUE, atol=1e-10)
    assert float(sol.rms) < 1e-10
    sol_gn = solve_points(Q, method="gn")
    np.testing.assert_allclose(sol_gn.x["T"], T_TRUE, atol=1e-10)


def test_closed_form_agreement_on_noisy_data():
    # Independent truth for the noisy optimum: Kabsch/Umeyama (SVD) solves this problem exactly.
    Q = np.asarray(measure(jax.random.PRNGKey(3)))
    P = np.asarray(POINTS)
    pc, qc = P.mean(0), Q.mean(0)
    U, _, Vt = np.linalg.svd((Q - qc).T @ (P - pc))
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    t = qc - R @ pc
    sol = solve_points(Q)
    np.testing.assert_allclose(sol.x["T"][:3, :3], R, atol=1e-9)
    np.testing.assert_allclose(sol.x["T"][:3, 3], t, atol=1e-9)


def test_covariance_matches_monte_carlo_spread(monte_carlo):
    _, sols = monte_carlo
    assert np.all(np.asarray(sols.status_code) == status.OK)
    err = jax.vmap(lambda T: se3.local(T_TRUE, T))(sols.x["T"])  # right-tangent error at truth
    empirical = np.std(np.asarray(err), axis=0)
    predicted = np.sqrt(np.mean(np.asarray(sols.std) ** 2, axis=0))
    ratio = predicted / empirical
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio
    # Whole-vector consistency: mean NEES close to 6 for 6 dof.
    nees = jnp.einsum("bi,bij,bj->b", err, jnp.linalg.inv(sols.covariance), err)
    assert 5.0 < float(jnp.mean(nees)) < 7.2
    # s^2 estimates the noise variance.
    np.testing.assert_allclose(np.mean(np.asarray(sols.noise_variance)), SIGMA**2, rtol=0.05)


def test_known_noise_gives_same_covariance_as_estimated(monte_carlo):
    Qs, sols = monte_carlo
    known = jc.least_squares(
        point_residual,
        {"T": jc.Pose(jnp.eye(4))},
        (POINTS, Qs[0]),
        weights=1.0 / SIGMA,
        noise="known",
    )
    assert float(known.noise_variance) == 1.0
    # (J^T W J)^-1 with the true sigma vs s^2 (J^T J)^-1: equal up to s^2 / sigma^2.
    scale = float(sols.noise_variance[0]) / SIGMA**2
    np.testing.assert_allclose(
        np.asarray(sols.covariance[0]), scale * np.asarray(known.covariance), rtol=1e-6
    )
    np.testing.assert_allclose(known.x["T"], sols.x["T"][0], atol=1e-10)


def test_vmap_equals_python_loop(monte_carlo):
    Qs, sols = monte_carlo
    for i in range(3):
        one = solve_points(Qs[i])
        np.testing.assert_allclose(one.x["T"], sols.x["T"][i], atol=1e-11)
        np.testing.assert_allclose(one.covariance, sols.covariance[i], rtol=1e-8, atol=1e-16)


def test_implicit_gradient_matches_central_differences():
    Q = measure(jax.random.PRNGKey(4))
    solve_jit = jax.jit(solve_points)

    def f(Q):
        T = solve_jit(Q).x["T"]
        return T[0, 3] + 0.5 * T[1, 2]  # mixes translation and rotation

    g = jax.jit(jax.grad(f))(Q)
    # the map is smooth: truncation ~1e-9 here, and the solves' round-off jitter (~1e-13) stays far
    # below
    eps = 1e-3
    for i, j in [(0, 0), (3, 1), (17, 2), (24, 0)]:
        E = jnp.zeros_like(Q).at[i, j].set(eps)
        fd = (f(Q + E) - f(Q - E)) / (2 * eps)
        np.testing.assert_allclose(g[i, j], fd, rtol=1e-5, atol=1e-12)


def test_singular_problem_reports_rank_deficiency():
    # Collinear points: the rotation about their line is not determined.
    line = jnp.linspace(-1.0, 1.0, 12)[:, None] * jnp.array([1.0, 0.0, 0.0])
    Q = se3.apply(T_TRUE, line) + 1e-3 * jax.random.normal(jax.random.PRNGKey(5), (12, 3))
    sol = jc.least_squares(point_residual, {"T": jc.Pose(jnp.eye(4))}, (line, Q))
    assert int(sol.status_code) == status.RANK_DEFICIENT
    assert "rank deficient" in sol.status
    assert int(sol.rank) == 5
    assert np.isinf(float(sol.std[0]))  # rotation about x (the line) is undetermined
    assert np.all(np.isfinite(np.asarray(sol.std[3:])))  # translation is determined
    assert np.isinf(float(sol.condition))


def test_robust_loss_rejects_gross_outliers():
    Q = measure(jax.random.PRNGKey(6))
    bad = jnp.arange(N_POINTS) % 5 == 0  # 20 % outliers of 0.5 (50 sigma)
    Q_out = Q + jnp.where(bad[:, None], 0.5, 0.0)
    clean = solve_points(Q)
    plain = solve_points(Q_out)
    for loss in ("huber", "cauchy"):
        robust = solve_points(Q_out, robust=loss)
        err_r = se3.distance(robust.x["T"], T_TRUE)[1]
        err_c = se3.distance(clean.x["T"], T_TRUE)[1]
        err_p = se3.distance(plain.x["T"], T_TRUE)[1]
        assert err_r < 0.2 * err_p
        if loss == "cauchy":  # redescending: outliers lose almost all influence
            assert err_r < 3.0 * err_c + 1e-3
        w = np.asarray(robust.robust_weights)
        assert w[np.asarray(bad)].max() < w[~np.asarray(bad)].min()


def test_mixed_pose_and_vector_unknowns():
    # q = s R p + t with an unknown scale s (a similarity), solved as Pose + scalar vector.
    s_true = 1.7
    Q = s_true * (POINTS @ T_TRUE[:3, :3].T) + T_TRUE[:3, 3]

    def residual(x, P):
        T, s = x["T"].T, x["scale"][0]
        return s * (P @ T[:3, :3].T) + T[:3, 3] - Q

    sol = jc.least_squares(residual, {"T": jc.Pose(jnp.eye(4)), "scale": jnp.array([1.0])}, POINTS)
    assert sol.status == "ok"
    np.testing.assert_allclose(sol.x["scale"], [s_true], atol=1e-10)
    np.testing.assert_allclose(sol.x["T"], T_TRUE, atol=1e-10)
    assert sol.covariance.shape == (7, 7)
    text = sol.summary()
    assert "1-sigma rotation (deg" in text and "scale:" in text


def test_summary_reports_degrees_and_unit(monte_carlo):
    Qs, _ = monte_carlo
    sol = jc.least_squares(point_residual, {"T": jc.Pose(jnp.eye(4))}, (POINTS, Qs[0]), unit="m")
    text = sol.summary()
    assert "status: ok" in text and "1-sigma translation (m," in text
    deg = np.degrees(np.asarray(sol.std[:3]))
    assert f"{deg[0]:.4g}" in text


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"method": "bfgs"}, "method must be"),
        ({"robust": "tukey"}, "robust must be"),
        ({"noise": "guess"}, "noise must be"),
        ({"rank_tol": float("nan")}, "rank_tol must be positive and finite"),
        ({"rank_tol": 1.5}, r"rank_tol must be in \(0, 1\)"),
        ({"robust": "huber", "robust_threshold": -1.0}, "robust_threshold must be positive"),
    ],
)
def test_bad_options_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        solve_points(measure(jax.random.PRNGKey(0)), **kwargs)


def test_bad_inputs_raise_clear_errors():
    Q = measure(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="not finite"):
        solve_points(Q.at[3, 1].set(jnp.nan))
    not_rotation = jnp.eye(4).at[0, 0].set(2.0)
    with pytest.raises(ValueError, match="not a rigid transform"):
        jc.least_squares(point_residual, {"T": jc.Pose(not_rotation)}, (POINTS, Q))
    with pytest.raises(ValueError, match="cannot determine"):
        jc.least_squares(point_residual, {"T": jc.Pose(jnp.eye(4))}, (POINTS[:1], Q[:1]))


def test_under_jit_problems_become_status_codes():
    Q = measure(jax.random.PRNGKey(0)).at[2, 2].set(jnp.nan)
    sol = jax.jit(solve_points)(Q)
    assert int(sol.status_code) == status.NONFINITE
    assert sol.status.startswith("non-finite")


def test_large_initial_rotation_converges():
    # 170 degrees away from the truth: the re-centred solve still converges.
    T0 = T_TRUE @ se3.exp(jnp.array([0.0, 0.0, np.radians(170.0), 0.5, 0.5, 0.5]))
    Q = se3.apply(T_TRUE, POINTS)
    sol = jc.least_squares(point_residual, {"T": jc.Pose(T0)}, (POINTS, Q))
    np.testing.assert_allclose(sol.x["T"], T_TRUE, atol=1e-9)
    assert bool(so3.is_rotation(sol.x["T"][:3, :3], 1e-12))


def test_closed_form_jacobian_option_matches_lstsq():
    # jacobian=(x, args) -> (r, J) steers the steps; the optimum and covariance must be those of
    # the residual itself: here a linear one, whose answer numpy's lstsq gives independently.
    rng = np.random.default_rng(4)
    A, b = rng.standard_normal((30, 4)), rng.standard_normal(30)

    def residual(x, args):
        A, b = args
        return A @ x - b

    def jacobian(x, args):
        A, b = args
        return A @ x - b, A

    args = (jnp.asarray(A), jnp.asarray(b))
    sol = jc.least_squares(residual, jnp.zeros(4), args, jacobian=jacobian)
    ref = jc.least_squares(residual, jnp.zeros(4), args)
    x_np = np.linalg.lstsq(A, b, rcond=None)[0]
    np.testing.assert_allclose(np.asarray(sol.x), x_np, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(sol.covariance), np.asarray(ref.covariance), rtol=1e-9)
    with pytest.raises(ValueError, match="not both"):
        jc.least_squares(
            residual, jnp.zeros(4), args, jacobian=jacobian, normal_equations=lambda x, a, w: None
        )


def test_rank_counting_median_equals_numpys_nanmedian():
    """solve._robust.nanmedian (rank counting, the outlier screen's median) against numpy's sorted
    nanmedian: odd and even counts, ties, NaN left out, an all-NaN column (NaN), and the sorting
    path beyond RANK_MEDIAN_MAX."""
    from jaxcal.solve import _robust

    rng = np.random.default_rng(0)
    f = jax.jit(_robust.nanmedian)
    for n in (1, 2, 7, 20, _robust.RANK_MEDIAN_MAX + 5):
        x = rng.normal(size=(n, 4))
        x[:, 1] = np.round(x[:, 1])  # ties
        x[rng.random(n) < 0.3, 2] = np.nan
        x[:, 3] = np.nan
        with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
            expected = np.nanmedian(x, axis=0)
        np.testing.assert_array_equal(np.asarray(f(jnp.asarray(x))), expected)


def test_float_options_and_unit_compile_nothing_new():
    # rtol/atol/rank_tol/robust_threshold are run-time arrays and the unit a label set outside the
    # program (issue 19): changing them reuses the compiled solve, and the new values take effect.
    from jaxcal.solve import _least_squares

    Q = measure(jax.random.PRNGKey(11))
    Q_out = Q + jnp.where((jnp.arange(N_POINTS) % 5 == 0)[:, None], 0.5, 0.0)
    first = solve_points(Q_out, robust="huber", robust_threshold=0.05, rank_tol=1e-12)
    programs = _least_squares._solve._cached._cache_size()
    other = solve_points(
        Q_out, robust="huber", robust_threshold=0.005, rank_tol=0.5, rtol=1e-10, unit="m"
    )
    assert _least_squares._solve._cached._cache_size() == programs
    assert other.unit == "m" and first.unit == ""
    # rank_tol 0.5 of the unit-scaled information counts weak directions as undetermined
    assert int(first.rank) == 6 and int(other.rank) < 6
    # a threshold below the noise (0.01 per component) down-weights clean blocks too
    assert np.sum(np.asarray(other.robust_weights) < 1) > np.sum(
        np.asarray(first.robust_weights) < 1
    )


def _component_problem(n, seed=0):
    """Blocks ``y_i = x + e_i`` (``x`` in R^3) with ``Cov(e_i) = diag(s) + t a_i a_i^T``: a shared
    per-column noise and one whose direction ``a_i`` differs per block (as a robot pose's noise
    through each pose's lever arm)."""
    rng = np.random.default_rng(seed)
    s, t = np.array([0.04, 0.01, 0.09]), 0.5
    a = rng.normal(size=(n, 3)) * rng.uniform(0.2, 2.0, size=(n, 1))
    D = (a[:, :, None] * a[:, None, :])[:, None]
    S = np.diag(s) + t * D[:, 0]
    e = np.einsum("nij,nj->ni", np.linalg.cholesky(S), rng.normal(size=(n, 3)))
    x = np.array([1.0, -2.0, 0.5])
    return x + e, D, S


def test_noise_components_weigh_each_block_by_its_own_covariance():
    """With the variance components estimated (noise_components), the estimate is the GLS one with
    the true covariances to 0.15 of its 1-sigma (800 blocks), and so is the reported 1-sigma; the
    per-column estimate alone is visibly less efficient (its 1-sigma is larger)."""
    y, D, S = _component_problem(800)
    Si = np.linalg.inv(S)
    info = Si.sum(0)
    x_gls = np.linalg.solve(info, np.einsum("nij,nj->i", Si, y))
    std_gls = np.sqrt(np.diag(np.linalg.inv(info)))

    def fit(**kw):
        return jc.least_squares(
            lambda x, d: d - x, jnp.zeros(3), jnp.asarray(y), noise_groups=(0, 1, 2), **kw
        )

    sol = fit(noise_components=jnp.asarray(D))  # no relative floor: the components dominate
    assert np.all(np.abs(np.asarray(sol.x) - x_gls) < 0.15 * std_gls)
    np.testing.assert_allclose(np.asarray(sol.std), std_gls, rtol=0.05)
    plain = fit()
    assert np.all(np.asarray(plain.std) > 1.05 * std_gls)


# Slow (~15 s of compiles for the gradient program).
@pytest.mark.slow
def test_noise_components_gradient_matches_central_differences():
    """Differentiable, noise estimate included: central differences of the same call."""
    y, D, _ = _component_problem(800)
    k, e = 17, np.array([0.3, -0.2, 0.5])

    def f(h):
        yk = jnp.asarray(y).at[k].add(h * jnp.asarray(e))
        r = jc.least_squares(
            lambda x, d: d - x,
            jnp.zeros(3),
            yk,
            noise_groups=(0, 1, 2),
            noise_components=jnp.asarray(D),
            noise_at="start",
        )
        return r.x[0] + r.x[2]

    ad = float(jax.grad(f)(0.0))
    fd = float((f(1e-4) - f(-1e-4)) / 2e-4)
    assert abs(ad - fd) <= 1e-4 * abs(fd) and abs(fd) > 1e-6


def test_noise_components_bad_options_raise():
    y, D, _ = _component_problem(10)
    f = lambda x, d: d - x  # noqa: E731
    with pytest.raises(ValueError, match="needs noise_groups"):
        jc.least_squares(f, jnp.zeros(3), jnp.asarray(y), noise_components=jnp.asarray(D))
    with pytest.raises(ValueError, match="noise_components must have shape"):
        jc.least_squares(
            f, jnp.zeros(3), jnp.asarray(y), noise_groups=(0, 1, 2), noise_components=D[:5]
        )


def test_covariance_rule_values_and_derivatives_match_the_matrix_inverse():
    # The full-rank covariance reuses the inverse computed for the rank test; its derivatives
    # (first and second order) must be those of s2 * inv(info).
    from jaxcal.solve._covariance import covariance_from_information

    rng = np.random.default_rng(4)
    A = rng.normal(size=(6, 9)) * np.array([1.0, 1.0, 1.0, 100.0, 100.0, 100.0])[:, None]
    info = jnp.asarray(A @ A.T)
    M = jnp.asarray(rng.normal(size=(6, 6)))

    def ours(S):
        return jnp.sum(M * covariance_from_information(S, 2.0)[0])

    def reference(S):
        return jnp.sum(M * 2.0 * jnp.linalg.inv(S))

    cov, std, rank, _ = covariance_from_information(info, 2.0)
    np.testing.assert_allclose(np.asarray(cov), 2.0 * np.linalg.inv(np.asarray(info)), rtol=1e-9)
    assert int(rank) == 6
    # (jitted: eagerly, each of the derivative's operations would compile a program of its own)
    g, g_ref = jax.jit(jax.grad(ours))(info), jax.grad(reference)(info)
    np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-8, atol=1e-14)
    h, h_ref = jax.jit(jax.hessian(ours))(info), jax.hessian(reference)(info)
    np.testing.assert_allclose(np.asarray(h), np.asarray(h_ref), rtol=1e-7, atol=1e-14)
    # Rank deficient: the undetermined parameter's variance is infinite, the others finite.
    B = np.asarray(info).copy()
    B[:, 5] = B[5, :] = 0.0
    _, std_def, rank_def, cond_def = covariance_from_information(jnp.asarray(B), 2.0)
    assert int(rank_def) == 5 and np.isinf(float(std_def[5])) and np.isinf(float(cond_def))
    assert np.all(np.isfinite(np.asarray(std_def[:5])))


def test_negative_max_steps_is_refused():
    with pytest.raises(ValueError, match="least_squares: max_steps must be an integer >= 0"):
        solve_points(measure(jax.random.PRNGKey(0)), max_steps=-1)
