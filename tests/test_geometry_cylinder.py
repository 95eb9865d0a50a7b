"""Cylinder (constrained quadric and geometric LM) and cube corner against simulated truth,
including the partial-arc case (60 degree arc, 0.05 mm noise) against the Cramer-Rao bound."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.geometry._common import perp_basis
from jaxcal.geometry._cylinder import cylinder_residuals
from jaxcal.lie import se3

KEY = jax.random.PRNGKey(4)
TRIALS = 200
POINT = jnp.array([5.0, -3.0, 10.0])
AXIS = jnp.array([0.3, -0.2, 1.0]) / jnp.linalg.norm(jnp.array([0.3, -0.2, 1.0]))
RADIUS = 25.0
SIGMA = 0.05
N = 150


def _coverage(err, std):
    return np.sqrt(np.mean(np.asarray(err) ** 2, 0)) / np.sqrt(np.mean(np.asarray(std) ** 2, 0))


@pytest.fixture(scope="module")
def arc_fits():
    """Noise-free element 0, then TRIALS noisy draws of a 60-degree arc; both methods, one call
    each."""
    clean = jc.sim.cylinder_points(KEY, POINT, AXIS, RADIUS, n=N, arc=np.pi / 3, length=40.0)
    P = jnp.concatenate(
        [clean[None], clean + SIGMA * jax.random.normal(jax.random.fold_in(KEY, 1), (TRIALS, N, 3))]
    )
    return clean, P, jc.fit_cylinder(P, "quadric", hint=AXIS), jc.fit_cylinder(P, "lm", hint=AXIS)


def _chart_errors(f):
    """Truth in each estimate's chart: [a, b, s, t, radius]."""
    e1, e2 = f.basis[:, 0], f.basis[:, 1]
    a = jnp.einsum("j,nj->n", AXIS, e1)
    b = jnp.einsum("j,nj->n", AXIS, e2)
    near = POINT + jnp.einsum("nj,j->n", f.point - POINT, AXIS)[:, None] * AXIS
    s = jnp.einsum("nj,nj->n", near - f.point, e1)
    t = jnp.einsum("nj,nj->n", near - f.point, e2)
    return jnp.stack([a, b, s, t, RADIUS - f.radius], -1)


def test_noise_free_exact_both_methods(arc_fits):
    _, _, fq, fl = arc_fits
    for f in (fq, fl):
        np.testing.assert_allclose(f.axis[0], AXIS, atol=1e-9)
        np.testing.assert_allclose(f.radius[0], RADIUS, atol=1e-9)
        assert np.max(np.abs(_chart_errors(f)[0])) < 1e-9


def test_quadric_always_a_true_cylinder_on_partial_arcs(arc_fits):
    _, P, fq, _ = arc_fits
    r = np.asarray(fq.radius[1:])
    assert np.all(np.isfinite(r)) and np.all(r > 0)
    np.testing.assert_allclose(np.linalg.norm(fq.axis, axis=-1), 1.0, atol=1e-12)
    # the returned cylinder fits the data (not a cone or an elliptic section passing as one)
    assert np.all(np.asarray(fq.residual_rms[1:]) < 3 * SIGMA)
    assert np.all(np.asarray(fq.status_code) == 0)


def test_lm_partial_arc_unbiased_at_cramer_rao_and_no_worse_than_quadric(arc_fits):
    clean, P, fq, fl = arc_fits
    assert np.all(np.asarray(fl.status_code[1:]) == 0)
    err_lm = np.asarray(fl.radius[1:] - RADIUS)
    err_q = np.asarray(fq.radius[1:] - RADIUS)
    # Cramer-Rao bound at the truth (the design is fixed): J of the orthogonal distances in the
    # chart
    e1, e2 = perp_basis(AXIS)
    J = jax.jacfwd(lambda d: cylinder_residuals(AXIS, POINT, e1, e2, RADIUS, d, clean))(
        jnp.zeros(5)
    )
    crb = SIGMA**2 * np.linalg.inv(np.asarray(J.T @ J))
    sigma_r = np.sqrt(crb[4, 4])
    ratio = np.mean(np.abs(err_lm)) / (np.sqrt(2 / np.pi) * sigma_r)
    assert 1 / 1.3 < ratio < 1.3, ratio
    assert abs(np.mean(err_lm)) < 4 * sigma_r / np.sqrt(TRIALS)  # unbiased
    assert np.mean(np.abs(err_lm)) <= np.mean(np.abs(err_q))
    # the reported 1-sigma matches the Monte-Carlo errors on every chart coordinate
    cov = _coverage(_chart_errors(fl)[1:], fl.std[1:])
    assert np.all((cov > 0.8) & (cov < 1.25)), cov


def test_cylinder_degenerate_inputs():
    P = np.random.default_rng(1).normal(size=(30, 3))
    P[:, 1] = 2.0
    with pytest.raises(ValueError, match="coplanar"):
        jc.fit_cylinder(P)
    with pytest.raises(ValueError, match="at least 9"):
        jc.fit_cylinder(P[:5])
    with pytest.raises(ValueError, match="method"):
        jc.fit_cylinder(P, "ransac")


@pytest.mark.parametrize("method", ["quadric", "lm"])
def test_nine_points_the_fewest_allowed_fit_exactly(method):
    # Nine points fix the 10-coefficient quadric up to scale (its matrix is 9 x 10, once a shape
    # error inside the quadric's SVD).
    P = jc.sim.cylinder_points(KEY, POINT, AXIS, RADIUS, n=9, arc=1.5 * np.pi, length=40.0)
    f = jc.fit_cylinder(P, method)
    assert abs(float(f.radius) - RADIUS) < 1e-6
    assert float(jnp.abs(f.axis @ AXIS)) > 1 - 1e-10


# ------------------------------------------------------------------------------------ cube corner
T_CORNER = se3.from_rt(
    jc.lie.so3.exp_matrix(jnp.array([0.7, -0.4, 1.3])), jnp.array([300.0, -150.0, 20.0])
)


def test_cube_corner_exact_and_coverage():
    sigma = 0.01
    clean = jc.sim.cube_corner_points(KEY, T_CORNER, n_per_face=30, size=40.0)
    ks = jax.random.split(jax.random.fold_in(KEY, 3), 3)
    faces = [
        jnp.concatenate([c[None], c + sigma * jax.random.normal(k, (TRIALS, *c.shape))])
        for k, c in zip(ks, clean, strict=False)
    ]
    f = jc.fit_cube_corner(*faces)
    assert np.all(f.status_code == 0)
    np.testing.assert_allclose(f.T[0], T_CORNER, atol=1e-9)
    cov = _coverage(se3.local(f.T[1:], T_CORNER), f.std[1:])
    assert np.all((cov > 0.8) & (cov < 1.25)), cov
    with pytest.raises(ValueError, match="left-handed"):
        jc.fit_cube_corner(clean[0], clean[2], clean[1])
    with pytest.raises(ValueError, match="parallel"):
        jc.fit_cube_corner(clean[0], clean[0] + 1.0, clean[2])
