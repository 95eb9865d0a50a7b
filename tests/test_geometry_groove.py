"""Groove-line tool frame (SVD and ODR) and the probe/marker helper against simulated truth."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.lie import se3

KEY = jax.random.PRNGKey(9)
TRIALS = 300
T_CAM_TOOL = se3.from_rt(
    jc.lie.so3.exp_matrix(jnp.array([0.4, -1.1, 2.0])), jnp.array([40.0, -25.0, 950.0])
)
SIGMA = jc.sim.POLARIS_NOISE_RMS / np.sqrt(3)  # per coordinate


def _coverage(err, std):
    return np.sqrt(np.mean(np.asarray(err) ** 2, 0)) / np.sqrt(np.mean(np.asarray(std) ** 2, 0))


@pytest.fixture(scope="module")
def batch():
    clean = jc.sim.groove_plate(KEY, T_CAM_TOOL, n_per_groove=20, length=40.0, noise_rms=0.0)
    ks = jax.random.split(jax.random.fold_in(KEY, 1), 3)

    def add(k, a):
        return jnp.concatenate([a[None], a + SIGMA * jax.random.normal(k, (TRIALS, *a.shape))])

    return add(ks[0], clean.points_x), add(ks[1], clean.points_y), add(ks[2], clean.origin)


@pytest.mark.parametrize("method", ["svd", "odr"])
def test_groove_exact_and_coverage(batch, method):
    px, py, o = batch
    f = jc.groove_frame(px, py, o, method=method)
    assert np.all(f.status_code == 0)
    np.testing.assert_allclose(f.T[0], T_CAM_TOOL, atol=1e-9)
    err = se3.local(f.T[1:], T_CAM_TOOL)
    cov = _coverage(err, f.std[1:])
    assert np.all((cov > 0.8) & (cov < 1.25)), (method, cov)


def test_odr_no_worse_than_svd(batch):
    px, py, o = batch
    errs = {}
    for m in ("svd", "odr"):
        f = jc.groove_frame(px, py, o, method=m)
        ang, dist = se3.distance(f.T[1:], T_CAM_TOOL)
        errs[m] = (np.sqrt(np.mean(ang**2)), np.sqrt(np.mean(dist**2)))
    # ODR uses both grooves for every axis and the orthogonality constraint
    assert errs["odr"][0] <= errs["svd"][0] * 1.02
    assert errs["odr"][1] <= errs["svd"][1] * 1.02


def test_odr_gradient_matches_finite_differences(batch):
    px, py, o = (a[1] for a in batch)

    def fn(X):
        return jc.groove_frame(X, py, o, method="odr").T[0, 3]

    V = jax.random.normal(jax.random.fold_in(KEY, 7), px.shape)
    g = jax.grad(fn)(px)
    h = 1e-5
    fd = (fn(px + h * V) - fn(px - h * V)) / (2 * h)  # eager calls (same shapes as the probe test)
    np.testing.assert_allclose(jnp.sum(g * V), fd, rtol=1e-4, atol=1e-8)


def test_groove_degenerate_inputs(batch):
    px, py, o = (a[0] for a in batch)
    with pytest.raises(ValueError, match="parallel"):
        jc.groove_frame(px, px + 3.0, o)
    with pytest.raises(ValueError, match="at least 3"):
        jc.groove_frame(px[:2], py, o)
    with pytest.raises(ValueError, match="method"):
        jc.groove_frame(px, py, o, method="qr")
    with pytest.raises(ValueError, match="NaN"):
        jc.groove_frame(px, py, o.at[0].set(jnp.nan))


def test_probe_helper_recovers_marker_tool_exactly():
    T_cam_marker = se3.from_rt(
        jc.lie.so3.exp_matrix(jnp.array([0.1, 0.3, -0.2])), jnp.array([-60.0, 10.0, 1000.0])
    )
    T_marker_tool = se3.from_rt(
        jc.lie.so3.exp_matrix(jnp.array([0.2, -0.1, 0.5])), jnp.array([30.0, -20.0, 55.0])
    )
    tip_true = jnp.array([0.5, -1.0, 160.0])
    s = jc.sim.groove_probe_session(
        KEY, T_cam_marker, T_marker_tool, tip_true, n_per_groove=20, trans_noise_rms=0.0, n_marker=3
    )
    f = jc.tool_frame_from_probe(
        s.T_cam_probe_x, s.T_cam_probe_y, s.T_cam_probe_origin, s.T_cam_marker, tip_true
    )
    np.testing.assert_allclose(f.T, T_marker_tool, atol=1e-9)
    assert "groove-odr" in f.summary()


def test_frame_does_not_depend_on_point_order_when_origin_is_given(batch):
    """Two passes, sorted or merged files: with the touched origin each axis points from the origin
    towards its groove's points, so shuffled and reversed points give the same noise-free frame.
    Without an origin the documented first -> last rule applies (reversing both grooves turns the
    frame 180 degrees about z)."""
    px, py, o = (a[0] for a in batch)
    rng = np.random.default_rng(3)
    orders = [np.arange(20), rng.permutation(20), np.arange(20)[::-1]]
    for k, ix in enumerate(orders):
        iy = orders[(k + 1) % 3]
        f = jc.groove_frame(px[ix], py[iy], o, method="odr")
        np.testing.assert_allclose(f.T, T_CAM_TOOL, atol=1e-9)
    fs = jc.groove_frame(
        jnp.stack([px[ix] for ix in orders]),
        jnp.stack([py[ix] for ix in orders[::-1]]),
        jnp.stack([o] * 3),
        method="svd",
    )
    np.testing.assert_allclose(fs.T, jnp.broadcast_to(T_CAM_TOOL, (3, 4, 4)), atol=1e-9)
    flipped = jc.groove_frame(px[::-1], py[::-1], None, method="odr")
    Rz180 = np.diag([-1.0, -1.0, 1.0])
    np.testing.assert_allclose(flipped.T[:3, :3], T_CAM_TOOL[:3, :3] @ Rz180, atol=1e-9)


def test_mean_pose_validates_its_poses():
    reflected = np.tile(np.eye(4), (3, 1, 1))
    reflected[0, :3, 0] *= -1
    cases = [
        (np.full((3, 4, 4), np.nan), "NaN"),
        (reflected, r"\[0\]: not a rigid transform: rotation block is a reflection"),
        (np.zeros((0, 4, 4)), "at least 1"),
        (np.eye(4), r"\(N, 4, 4\) poses with N >= 1, got shape \(4, 4\)"),
        (np.tile(np.eye(3), (3, 1, 1)), r"got shape \(3, 3, 3\)"),
    ]
    for T, match in cases:
        with pytest.raises(ValueError, match="mean_pose: T.*" + match):
            jc.mean_pose(T)


def test_probe_tips_names_the_pose_counts_that_disagree():
    T = np.tile(np.eye(4), (5, 1, 1))
    with pytest.raises(ValueError, match=r"T_cam_marker holds \(3,\) poses but T_cam_probe \(5,\)"):
        jc.probe_tips(T, [1.0, 2.0, 3.0], T[:3])
