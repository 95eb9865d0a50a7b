"""Flange laser model calibration (beam origin and direction plus the scanned target) against
simulated ILD1700-like scans: exact without noise, reported 1-sigma vs Monte-Carlo,
identifiability."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc

KEY = jax.random.PRNGKey(17)
TRIALS = 200
ORIGIN = jnp.array([12.0, -8.0, 60.0])
U = jnp.array([0.05, -0.03, 1.0]) / jnp.linalg.norm(jnp.array([0.05, -0.03, 1.0]))
N_PL = jnp.array([0.1, 0.05, 1.0]) / jnp.linalg.norm(jnp.array([0.1, 0.05, 1.0]))
H_PL = 5.0
START = dict(
    origin0=ORIGIN + jnp.array([2.0, -1.0, 3.0]), direction0=U + jnp.array([0.03, 0.02, 0.0])
)


def _plane_aims(key, n):
    xy = jax.random.uniform(key, (n, 2), minval=-80, maxval=80)
    return jnp.concatenate([xy, ((H_PL - xy @ N_PL[:2]) / N_PL[2])[:, None]], -1)


def _coverage(err, std):
    return np.sqrt(np.mean(np.asarray(err) ** 2, 0)) / np.sqrt(np.mean(np.asarray(std) ** 2, 0))


def _untilted(n):
    """The flange only translates: the plane normal in the flange frame never changes (§5)."""
    T = jc.sim.laser_poses(
        jax.random.fold_in(KEY, 5),
        _plane_aims(jax.random.fold_in(KEY, 3), n),
        ORIGIN,
        U,
        max_tilt=0.0,
    )
    T = T.at[:, :3, :3].set(T[0, :3, :3])
    beam = T[0, :3, :3] @ U
    d = (H_PL - (jnp.einsum("nij,j->ni", T[:, :3, :3], ORIGIN) + T[:, :3, 3]) @ N_PL) / (
        beam @ N_PL
    )
    return T, d


def test_plane_target_exact_coverage_and_identifiability():
    sigma = jc.sim.ILD1700_NOISE
    T = jc.sim.laser_poses(KEY, _plane_aims(jax.random.fold_in(KEY, 1), 60), ORIGIN, U)
    scan = jc.sim.laser_scan(KEY, T, ORIGIN, U, ("plane", N_PL, H_PL), noise=0.0)
    assert scan.num_dropped == 0 and np.all((scan.distances > 45) & (scan.distances < 95))
    n = scan.distances.shape[0]
    Tu, du = _untilted(n)
    # batch: [noise-free, TRIALS noisy, untilted]: one compiled call
    d = jnp.concatenate(
        [
            scan.distances[None],
            scan.distances + sigma * jax.random.normal(jax.random.fold_in(KEY, 2), (TRIALS, n)),
            du[None],
        ]
    )
    Tb = jnp.concatenate([jnp.broadcast_to(scan.T_base_flange, (TRIALS + 1, n, 4, 4)), Tu[None]])
    f = jc.calibrate_laser(Tb, d, "plane", **START)
    assert np.all(f.status_code[:-1] == 0)
    np.testing.assert_allclose(f.origin[0], ORIGIN, atol=1e-9)
    np.testing.assert_allclose(f.direction[0], U, atol=1e-12)
    sgn = np.sign(np.asarray(f.plane_normal @ N_PL))
    np.testing.assert_allclose(f.plane_offset[0], sgn[0] * H_PL, atol=1e-9)
    # errors in each estimate's chart: origin, direction (a, b), normal (a, b), offset
    k = slice(1, TRIALS + 1)
    eb, pb = f.basis[k], f.plane_basis[k]
    n_true = sgn[k, None] * N_PL
    err = jnp.concatenate(
        [
            ORIGIN - f.origin[k],
            jnp.einsum("j,nkj->nk", U, eb),
            jnp.einsum("nj,nkj->nk", n_true, pb),
            (sgn[k] * H_PL - f.plane_offset[k])[:, None],
        ],
        -1,
    )
    cov = _coverage(err, f.std[k])
    assert np.all((cov > 0.8) & (cov < 1.25)), cov
    assert "singular values" in jax.tree_util.tree_map(lambda x: x[0], f).summary()
    # untilted poses: reported as not identifiable, not as a number
    last = jax.tree_util.tree_map(lambda x: x[-1], f)
    assert int(last.status_code) == jc.solve.status.RANK_DEFICIENT
    assert int(last.rank) < 8
    assert "not identifiable" in last.summary()


def test_sphere_target_exact():
    c, rho = jnp.array([10.0, 20.0, -30.0]), 25.0
    g = jax.random.normal(jax.random.fold_in(KEY, 4), (40, 3))
    g = g.at[:, 2].set(jnp.abs(g[:, 2]) + 0.5)
    g = g / jnp.linalg.norm(g, axis=-1, keepdims=True)
    T = jc.sim.laser_poses(KEY, c + rho * g, ORIGIN, U, max_tilt=0.3)
    scan = jc.sim.laser_scan(KEY, T, ORIGIN, U, ("sphere", c, rho), noise=0.0)
    f = jc.calibrate_laser(
        scan.T_base_flange,
        scan.distances,
        "sphere",
        origin0=ORIGIN + jnp.array([1.0, -1.0, 1.0]),
        direction0=U,
    )
    assert f.status == "ok"
    np.testing.assert_allclose(f.origin, ORIGIN, atol=1e-9)
    np.testing.assert_allclose(f.sphere_center, c, atol=1e-9)
    np.testing.assert_allclose(f.sphere_radius, rho, atol=1e-9)


def test_bad_laser_arguments_raise_before_solving():
    T, d = np.tile(np.eye(4), (12, 1, 1)), np.ones(12)
    cases = [
        ({"direction0": (0, 1)}, r"direction0 must be a \(3,\) direction"),
        ({"direction0": (0, 0, 0)}, "direction0 is the zero vector"),
        ({"origin0": (np.nan, 0, 0)}, "origin0: contains NaN"),
        ({"origin0": (0, 0)}, "origin0: expected shape"),
        ({"target": "sphere", "radius": -5.0}, "radius must be positive"),
        # A radius with the plane target was silently ignored.
        ({"radius": 25.0}, "radius fixes the sphere target's radius; target='plane' has none"),
    ]
    for kw, match in cases:
        with pytest.raises(ValueError, match=match):
            jc.calibrate_laser(T, d, **kw)


def test_laser_points_takes_lists_and_checks_shapes():
    T, o, u, d = np.tile(np.eye(4), (4, 1, 1)), [1.0, 2.0, 3.0], [0.0, 0.0, 1.0], [1.0, 2, 3, 4]
    P = jc.laser_points(T.tolist(), o, u, d)
    np.testing.assert_allclose(np.asarray(P)[:, 2], [4.0, 5, 6, 7])
    with pytest.raises(ValueError, match=r"laser_points: distances: expected shape \(4,\)"):
        jc.laser_points(T, o, u, d[:-1])
    with pytest.raises(ValueError, match="laser_points: direction"):
        jc.laser_points(T, o, u[:2], d)
    with pytest.raises(ValueError, match="laser_points: origin: contains NaN"):
        jc.laser_points(T, [np.nan, 0.0, 0.0], u, d)


def test_plane_noise_is_the_readings_at_oblique_incidence():
    """The reading noise acts along the beam: at incidence angle ``theta`` it moves a point
    ``sigma cos(theta)`` off the plane. With the flange tilted up to 0.6 rad (mean ``cos^2`` about
    0.88), a residual in plane distance made the estimated noise variance ``0.88 sigma^2`` and,
    with ``sigma`` given, every reported 1-sigma 6-13 % too large (1000 problems of 40 readings:
    std ratios 0.87-0.94); in reading units, 0.94-1.03 and ``s^2 / sigma^2`` 0.999."""
    sigma, n = jc.sim.ILD1700_NOISE, 40
    T = jc.sim.laser_poses(
        jax.random.fold_in(KEY, 7),
        _plane_aims(jax.random.fold_in(KEY, 8), n),
        ORIGIN,
        U,
        max_tilt=0.6,
    )
    beam = jnp.einsum("nij,j->ni", T[:, :3, :3], U)
    cos2 = float(jnp.mean((beam @ N_PL) ** 2))
    assert cos2 < 0.92  # oblique enough for the check to tell the two noise models apart
    d_true = (H_PL - (jnp.einsum("nij,j->ni", T[:, :3, :3], ORIGIN) + T[:, :3, 3]) @ N_PL) / (
        beam @ N_PL
    )
    d = d_true + sigma * jax.random.normal(jax.random.fold_in(KEY, 9), (TRIALS, n))
    Tb = jnp.broadcast_to(T, (TRIALS, n, 4, 4))
    known = jc.calibrate_laser(Tb, d, "plane", sigma=sigma, **START)
    assert np.all(np.asarray(known.status_code) == 0)
    # the noise variance estimated from the residuals, |r|^2 / (n - 8), against the simulated one:
    # E = sigma^2, se of the mean of s^2/sigma^2 ~ sqrt(2/(n-8)/TRIALS)
    s2 = np.asarray(known.residual_rms) ** 2 * n / (n - 8)
    ratio = float(np.mean(s2)) / sigma**2
    assert abs(ratio - 1.0) < 4 * np.sqrt(2.0 / (n - 8) / TRIALS), (ratio, cos2)
    # known sigma: the errors whitened by the reported covariance have unit mean square per dof
    sgn = np.sign(np.asarray(known.plane_normal @ N_PL))
    err = jnp.concatenate(
        [
            ORIGIN - known.origin,
            jnp.einsum("j,nkj->nk", U, known.basis),
            jnp.einsum("nj,nkj->nk", sgn[:, None] * N_PL, known.plane_basis),
            (sgn * H_PL - known.plane_offset)[:, None],
        ],
        -1,
    )
    m2 = np.einsum("ni,nij,nj->n", err, np.linalg.inv(np.asarray(known.covariance)), err) / 8
    assert abs(float(np.mean(m2)) - 1.0) < 4 * np.sqrt(2.0 / 8 / TRIALS), float(np.mean(m2))


@pytest.mark.slow  # 10 s, mostly compiling the two-stage sphere solve for a batch
def test_sphere_noise_is_the_readings_at_oblique_incidence():
    """As for the plane, on a sphere cap: a residual in sphere distance carries the reading noise
    times the incidence cosine. Weighted by 1/|cos| at a first estimate and solved again, the
    estimated noise is the reading's and the reported 1-sigma holds. Monte-Carlo (1000 problems of
    40 readings, cap 57 deg, tilts up to 0.6 rad, mean cos^2 about 0.69): std ratios
    (empirical/reported) 0.72-0.79 with sigma given and s^2/sigma^2 0.685 before, 0.99-1.03 and
    0.989 after (100 readings: 0.95-1.04)."""
    sigma, n = jc.sim.ILD1700_NOISE, 40
    c, rho = jnp.array([10.0, 20.0, -30.0]), 25.0
    ang = jax.random.uniform(jax.random.fold_in(KEY, 10), (n, 2), maxval=jnp.array([1.0, 6.28]))
    g = jnp.stack(
        [jnp.sin(ang[:, 0]) * jnp.cos(ang[:, 1]), jnp.sin(ang[:, 0]) * jnp.sin(ang[:, 1])]
        + [jnp.cos(ang[:, 0])],
        -1,
    )
    T = jc.sim.laser_poses(jax.random.fold_in(KEY, 11), c + rho * g, ORIGIN, U, max_tilt=0.6)
    scan = jc.sim.laser_scan(KEY, T, ORIGIN, U, ("sphere", c, rho), noise=0.0)
    T, n = scan.T_base_flange, scan.distances.shape[0]
    beam = jnp.einsum("nij,j->ni", T[:, :3, :3], U)
    cos2 = float(jnp.mean(jnp.sum(beam * (scan.points - c), -1) ** 2) / rho**2)
    assert n >= 30 and cos2 < 0.8  # oblique enough for the check to tell the noise models apart
    d = scan.distances + sigma * jax.random.normal(jax.random.fold_in(KEY, 12), (TRIALS, n))
    f = jc.calibrate_laser(
        jnp.broadcast_to(T, (TRIALS, n, 4, 4)),
        d,
        "sphere",
        sigma=sigma,
        origin0=ORIGIN + jnp.array([1.0, -1.0, 1.0]),
        direction0=U,
    )
    assert np.all(np.asarray(f.status_code) == 0)
    s2 = np.asarray(f.residual_rms) ** 2 * n / (n - 9)
    ratio = float(np.mean(s2)) / sigma**2
    assert abs(ratio - 1.0) < 4 * np.sqrt(2.0 / (n - 9) / TRIALS), (ratio, cos2)
    err = jnp.concatenate(
        [
            ORIGIN - f.origin,
            jnp.einsum("j,nkj->nk", U, f.basis),
            c - f.sphere_center,
            (rho - f.sphere_radius)[:, None],
        ],
        -1,
    )
    m2 = np.einsum("ni,nij,nj->n", err, np.linalg.inv(np.asarray(f.covariance)), err) / 9
    assert abs(float(np.mean(m2)) - 1.0) < 4 * np.sqrt(2.0 / 9 / TRIALS), float(np.mean(m2))
