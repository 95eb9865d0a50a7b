"""Line, plane, sphere and pivot fits against simulated ground truth: exact on noise-free data,
reported 1-sigma matching Monte-Carlo errors, clear errors on degenerate input, gradients vs finite
differences."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc

KEY = jax.random.PRNGKey(20261212)
TRIALS = 300


def _unit(v):
    v = jnp.asarray(v, jnp.float64)
    return v / jnp.linalg.norm(v)


def _coverage(err, std):
    """Per component: RMS Monte-Carlo error over RMS reported 1-sigma (ideal 1)."""
    return np.sqrt(np.mean(np.asarray(err) ** 2, 0)) / np.sqrt(np.mean(np.asarray(std) ** 2, 0))


def _batch(clean, sigma, key, trials=TRIALS):
    """Element 0 the noise-free simulated data, then ``trials`` copies with fresh Gaussian noise
    (a fixed design): one compiled call covers the exactness and the Monte-Carlo checks."""
    noisy = clean + sigma * jax.random.normal(key, (trials, *clean.shape))
    return jnp.concatenate([clean[None], noisy])


# ------------------------------------------------------------------------------------------- line
P_LINE, U_LINE = jnp.array([3.0, -2.0, 10.0]), _unit([1.0, 2.0, -0.5])
SIG_LINE = 0.1


def test_line_exact_coverage_and_closed_form():
    P = _batch(jc.sim.line_points(KEY, P_LINE, U_LINE, n=30, length=40.0), SIG_LINE, KEY)
    f = jc.fit_line(P)
    assert np.all(f.status_code == 0)
    # noise-free: exact, oriented first -> last point, centroid on the line
    np.testing.assert_allclose(f.direction[0], U_LINE, atol=1e-12)
    q = f.point[0] - P_LINE
    assert np.linalg.norm(q - (q @ U_LINE) * U_LINE) < 1e-10
    assert float(f.residual_rms[0]) < 1e-10
    f1 = jax.tree_util.tree_map(lambda x: x[1], f)
    assert "line fit" in f1.summary()
    # noisy: Monte-Carlo errors in the estimate's chart vs the reported 1-sigma
    e1, e2 = f.basis[1:, 0], f.basis[1:, 1]
    a = jnp.einsum("j,nj->n", U_LINE, e1)
    b = jnp.einsum("j,nj->n", U_LINE, e2)
    pt = f.point[1:]
    near = P_LINE + jnp.einsum("nj,j->n", pt - P_LINE, U_LINE)[:, None] * U_LINE
    s = jnp.einsum("nj,nj->n", near - pt, e1)
    t = jnp.einsum("nj,nj->n", near - pt, e2)
    cov = _coverage(jnp.stack([a, b, s, t], -1), f.std[1:])
    assert np.all((cov > 0.8) & (cov < 1.25)), cov
    # docs/geometry.md, 'Line': var(direction) = sigma^2 / sum_i s_i^2
    ss = jnp.sum(jnp.linspace(-20, 20, 30) ** 2)
    np.testing.assert_allclose(
        np.sqrt(np.mean(f.std[1:, 0] ** 2)), SIG_LINE / np.sqrt(ss), rtol=0.05
    )


def test_line_gradient_matches_finite_differences():
    P = jc.sim.line_points(jax.random.fold_in(KEY, 2), P_LINE, U_LINE, n=30, noise=0.1)
    V = jax.random.normal(jax.random.fold_in(KEY, 3), P.shape)
    h = 1e-6
    fn = jax.jit(lambda X: jc.fit_line(X).direction[0])
    g = jax.grad(fn)(P)
    fd = (fn(P + h * V) - fn(P - h * V)) / (2 * h)
    np.testing.assert_allclose(jnp.sum(g * V), fd, rtol=1e-5, atol=1e-10)


def test_line_rejects_bad_input():
    P = jc.sim.line_points(KEY, P_LINE, U_LINE, n=30)
    with pytest.raises(ValueError, match="at least 3"):
        jc.fit_line(P[:2])
    with pytest.raises(ValueError, match="NaN"):
        jc.fit_line(P.at[4, 1].set(jnp.nan))
    with pytest.raises(ValueError, match="shape"):
        jc.fit_line(P[:, :2])
    with pytest.raises(ValueError, match="fit_line points: all points coincide"):
        jc.fit_line(jnp.broadcast_to(P_LINE, (30, 3)))


# ------------------------------------------------------------------------------------------ plane
N_PLANE = _unit([0.2, -0.3, 1.0])
C_PLANE = jnp.array([5.0, 1.0, 80.0])


def test_plane_exact_coverage_under_jit():
    sigma = 0.05
    P = _batch(jc.sim.plane_points(KEY, C_PLANE, N_PLANE, n=50), sigma, jax.random.fold_in(KEY, 4))
    f = jax.jit(lambda X: jc.fit_plane(X, hint=N_PLANE))(P)
    np.testing.assert_allclose(f.normal[0], N_PLANE, atol=1e-12)
    np.testing.assert_allclose(f.offset[0], C_PLANE @ N_PLANE, atol=1e-9)
    e1, e2 = f.basis[1:, 0], f.basis[1:, 1]
    a = jnp.einsum("j,nj->n", N_PLANE, e1)
    b = jnp.einsum("j,nj->n", N_PLANE, e2)
    h = jnp.einsum("j,nj->n", N_PLANE, C_PLANE - f.point[1:])
    cov = _coverage(jnp.stack([a, b, h], -1), f.std[1:])
    assert np.all((cov > 0.8) & (cov < 1.25)), cov


def test_plane_degenerate_inputs():
    with pytest.raises(ValueError, match="collinear"):
        jc.fit_plane(np.asarray(C_PLANE) + np.linspace(-1, 1, 50)[:, None] * np.asarray(N_PLANE))
    with pytest.raises(ValueError, match="at least 3"):
        jc.fit_plane(jnp.ones((2, 3)))


# ----------------------------------------------------------------------------------------- sphere
C_SPH, R_SPH = jnp.array([10.0, -5.0, 30.0]), 12.7


def test_sphere_exact_and_cap_coverage():
    sigma = 0.02
    P = _batch(
        jc.sim.sphere_points(KEY, C_SPH, R_SPH, n=40, cap_angle=1.0),
        sigma,
        jax.random.fold_in(KEY, 5),
    )
    f = jc.fit_sphere(P)
    assert np.all(f.status_code == 0)
    np.testing.assert_allclose(f.center[0], C_SPH, atol=1e-9)
    np.testing.assert_allclose(f.radius[0], R_SPH, atol=1e-9)
    err = jnp.concatenate([f.center[1:] - C_SPH, (f.radius[1:] - R_SPH)[:, None]], -1)
    cov = _coverage(err, f.std[1:])
    assert np.all((cov > 0.8) & (cov < 1.25)), cov
    # unbiased radius: mean error within 4 standard errors
    assert abs(float(np.mean(err[:, 3]))) < 4 * float(np.std(err[:, 3])) / np.sqrt(TRIALS)


def test_sphere_degenerate_inputs():
    P = np.random.default_rng(0).normal(size=(40, 3))
    P[:, 2] = 1.0
    with pytest.raises(ValueError, match="coplanar"):
        jc.fit_sphere(P)
    with pytest.raises(ValueError, match="at least 4"):
        jc.fit_sphere(P[:3])


def test_exactly_determined_fits_report_unknown_noise_as_infinite_sigma():
    # No redundancy (a sphere through 4 points, a plane through 3): the fit is exact, and its
    # noise cannot be estimated; every 1-sigma is infinite (it read ~1e-14 from round-off residuals
    # over a dof clamped to 1). With a known sigma the covariance is finite again.
    rng = np.random.default_rng(2)
    d = rng.normal(size=(4, 3))
    P = np.array([1.0, -2.0, 3.0]) + 5.0 * d / np.linalg.norm(d, axis=1, keepdims=True)
    for fit in (jc.fit_sphere(P, "lm"), jc.fit_sphere(P, "kasa"), jc.fit_plane(P[:3])):
        assert np.all(np.isfinite(np.asarray(fit.point if hasattr(fit, "point") else fit.center)))
        assert np.all(np.isinf(np.asarray(fit.std))) and np.isinf(float(fit.noise_variance))
        assert np.all(np.isinf(np.asarray(fit.covariance)))
    s = jc.fit_sphere(P, "lm")
    assert abs(float(s.radius) - 5.0) < 1e-9
    assert np.all(np.isfinite(np.asarray(jc.fit_sphere(P, "lm", sigma=0.01).std)))


# ------------------------------------------------------------------------------------------ pivot
TIP, PIVOT = jnp.array([4.0, -3.0, 140.0]), jnp.array([20.0, 30.0, -900.0])


def test_pivot_exact_and_coverage():
    clean = jc.sim.pivot_poses(KEY, TIP, PIVOT, n=30)
    noise = 0.25 / np.sqrt(3) * jax.random.normal(jax.random.fold_in(KEY, 6), (TRIALS, 30, 3))
    T = jnp.concatenate(
        [clean[None], jnp.broadcast_to(clean, (TRIALS, 30, 4, 4)).at[..., :3, 3].add(noise)]
    )
    f = jc.pivot_calibration(T)
    np.testing.assert_allclose(f.tip[0], TIP, atol=1e-9)
    np.testing.assert_allclose(f.pivot[0], PIVOT, atol=1e-9)
    err = jnp.concatenate([f.tip[1:] - TIP, f.pivot[1:] - PIVOT], -1)
    cov = _coverage(err, f.std[1:])
    assert np.all((cov > 0.8) & (cov < 1.25)), cov


def test_pivot_single_axis_is_rejected():
    # rotations about the y axis only (numpy: nothing to compile before the eager check)
    ang = np.linspace(-0.5, 0.5, 30)
    c, s = np.cos(ang), np.sin(ang)
    R = np.zeros((30, 3, 3))
    R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1.0, -s, c
    T1 = np.tile(np.eye(4), (30, 1, 1))
    T1[:, :3, :3] = R
    T1[:, :3, 3] = np.asarray(PIVOT) - R @ np.asarray(TIP)
    with pytest.raises(ValueError, match="single axis"):
        jc.pivot_calibration(T1)


_P = np.random.RandomState(0).normal(size=(12, 3))
_T = np.tile(np.eye(4), (12, 1, 1))
_SIGMA_FITS = {
    "fit_plane": lambda **kw: jc.fit_plane(_P, **kw),
    "fit_line": lambda **kw: jc.fit_line(_P, **kw),
    "fit_sphere": lambda **kw: jc.fit_sphere(_P, **kw),
    "fit_cylinder": lambda **kw: jc.fit_cylinder(_P, **kw),
    "pivot_calibration": lambda **kw: jc.pivot_calibration(_T, **kw),
    "groove_frame": lambda **kw: jc.groove_frame(_P, _P, **kw),
    "fit_cube_corner": lambda **kw: jc.fit_cube_corner(_P, _P, _P, **kw),
    "calibrate_laser": lambda **kw: jc.calibrate_laser(_T, np.ones(12), **kw),
}


@pytest.mark.parametrize("name", sorted(_SIGMA_FITS))
@pytest.mark.parametrize("sigma", [float("nan"), -1.0, 0.0, float("inf")])
def test_every_fit_refuses_a_bad_sigma_before_solving(name, sigma):
    with pytest.raises(ValueError, match=f"{name}: sigma must be positive and finite"):
        _SIGMA_FITS[name](sigma=sigma)


@pytest.mark.parametrize("fit", [jc.fit_plane, jc.fit_line])
@pytest.mark.parametrize("rank_tol", [float("nan"), 0.0, -1e-9, 1.0, 2.0])
def test_plane_and_line_refuse_a_rank_tol_outside_zero_one(fit, rank_tol):
    with pytest.raises(ValueError, match=f"{fit.__name__}: rank_tol must be"):
        fit(_P, rank_tol=rank_tol)


@pytest.mark.parametrize(
    "name, call",
    [
        ("fit_plane: hint", lambda h: jc.fit_plane(_P, hint=h)),
        ("fit_line: hint", lambda h: jc.fit_line(_P, hint=h)),
        ("fit_cylinder: hint", lambda h: jc.fit_cylinder(_P, hint=h)),
        ("groove_frame: x_hint", lambda h: jc.groove_frame(_P, _P, x_hint=h)),
        ("groove_frame: y_hint", lambda h: jc.groove_frame(_P, _P, y_hint=h)),
    ],
)
def test_direction_hints_must_be_finite_nonzero_3_vectors(name, call):
    with pytest.raises(ValueError, match=rf"{name} must be a \(3,\) direction, got shape \(2,\)"):
        call([1.0, 0.0])
    with pytest.raises(ValueError, match=f"{name} contains NaN"):
        call([np.nan, 0.0, 1.0])
    with pytest.raises(ValueError, match=f"{name} is the zero vector"):
        call([0.0, 0.0, 0.0])


@pytest.mark.slow
@pytest.mark.parametrize("n_points, cap", [(20, np.pi), (8, np.pi / 2)])
def test_sphere_one_sigma_is_calibrated_and_covers_as_student_t(n_points, cap):
    """fit_sphere's reported 1-sigma against the simulated truth over 4000 problems. An earlier
    check over 40 problems saw the 1-sigma intervals cover "slightly low"; with the noise estimated
    from N - 4 residual dof they should: (error / reported std) is Student's t with N - 4 dof, whose
    +-1 interval holds 0.668 (N = 20) or 0.626 (N = 8), not 0.683. Measured (2000 problems): std
    ratios (empirical/reported) 0.99 (N = 20) and 0.95-1.06 (N = 8), coverage 0.665-0.679
    (N = 20) and 0.62-0.64 (N = 8); with the noise given, 0.68-0.69."""
    from scipy import stats

    trials, noise = 4000, 0.05
    c_true, r_true = jnp.array([10.0, -5.0, 30.0]), 25.0
    keys = jax.random.split(jax.random.PRNGKey(23), trials)
    P = jax.vmap(
        lambda k: jc.sim.sphere_points(k, c_true, r_true, n=n_points, cap_angle=cap, noise=noise)
    )(keys)
    for sigma, p1 in ((None, 2 * stats.t.cdf(1.0, n_points - 4) - 1), (noise, 0.6827)):
        f = jc.fit_sphere(P, sigma=sigma)
        assert np.all(np.asarray(f.status_code) == 0)
        err = np.concatenate(
            [np.asarray(f.center - c_true), np.asarray(f.radius - r_true)[:, None]], 1
        )
        std = np.asarray(f.std)
        ratio = err.std(0) / np.sqrt(np.mean(std**2, 0))
        # 4 se of a std ratio, plus 3 % for the curvature of 8-point half-sphere fits (first-order
        # covariance, measured 0.95-1.06 there)
        assert np.all(np.abs(ratio - 1) < 4 / np.sqrt(2 * trials) + 0.03), ratio
        cover = np.mean(np.abs(err) < std, 0)
        assert np.all(np.abs(cover - p1) < 4 * np.sqrt(p1 * (1 - p1) / trials)), (cover, p1)
        if sigma is None:  # E[s^2] = sigma^2
            s2 = np.asarray(f.noise_variance) / noise**2
            assert abs(s2.mean() - 1) < 4 * s2.std() / np.sqrt(trials), s2.mean()
