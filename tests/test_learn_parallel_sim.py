"""jc.sim parallel platform: kinematics, LHS sampling, error sources and the PECNN data set."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.lie import se3
from jaxcal.sim import ParallelRobot, latin_hypercube, parallel_robot_dataset


def test_latin_hypercube_one_sample_per_stratum():
    lo, hi = np.array([-25.0, -15.0, 0.0]), np.array([25.0, 15.0, 0.1])
    x = np.asarray(latin_hypercube(jax.random.PRNGKey(0), 40, lo, hi))
    assert x.shape == (40, 3) and (x >= lo).all() and (x <= hi).all()
    strata = np.floor((x - lo) / (hi - lo) * 40).astype(int)
    for j in range(3):
        assert sorted(strata[:, j]) == list(range(40))


def test_forward_kinematics_inverts_inverse_kinematics():
    robot = ParallelRobot.create(jax.random.PRNGKey(1))
    H = robot.home @ se3.from_rt(
        jc.sim.euler_xyz(jnp.array([0.05, -0.03, 0.02])), jnp.array([20.0, -10.0, 15.0])
    )
    legs = robot.leg_lengths(H, actual=True)
    # Start 2 mm / 0.5 deg away: Newton must come back to H.
    start = se3.retract(H, jnp.array([0.005, -0.004, 0.006, 1.0, -1.5, 0.8]))
    back = robot.forward(legs, start)
    ang, dist = se3.distance(back, H)
    assert float(dist) < 1e-9 and float(ang) < 1e-11
    # Leg length by hand for leg 0: |t + R p0 - b0| with the actual joints.
    R, t = np.asarray(H[:3, :3]), np.asarray(H[:3, 3])
    p0 = np.asarray(robot.platform_joints[0] + robot.platform_joint_error[0])
    b0 = np.asarray(robot.base_joints[0] + robot.base_joint_error[0])
    assert abs(np.linalg.norm(t + R @ p0 - b0) - float(legs[0])) < 1e-10


@pytest.fixture(scope="module")
def sets():
    kw = dict(n_positions=6, n_attitudes=5, test_fraction=0.2)
    key = jax.random.PRNGKey(3)
    exact = parallel_robot_dataset(key, nonrigid_scale=0.0, camera_noise=(0.0, 0.0), **kw)
    real = parallel_robot_dataset(key, camera_noise=(0.0, 0.0), **kw)
    return exact, real


def test_dataset_shapes_split_and_lhs_grid(sets):
    exact, real = sets
    assert (
        real.H_cmd.shape == (30, 4, 4)
        and real.A_train.shape == (24, 4, 4)
        and real.B_test.shape == (6, 4, 4)
    )
    idx = np.concatenate([real.train_idx, real.test_idx])
    assert sorted(idx.tolist()) == list(range(30))
    # 6 positions x 5 attitudes: each position repeats 5 times, within the +-25/15/15 mm box.
    t = np.asarray(real.H_cmd[:, :3, 3] - real.robot.home[:3, 3])
    assert len(np.unique(np.round(t, 9), axis=0)) == 6
    assert (np.abs(t) <= np.array([25.0, 15.0, 15.0]) + 1e-9).all()
    assert bool(jnp.all(se3.is_pose(real.A_train))) and bool(jnp.all(se3.is_pose(real.B_train)))


def test_exact_robot_is_rigid_and_errors_make_it_non_rigid(sets):
    exact, real = sets
    X = exact.X
    # Exact robot, noise-free camera: reached = commanded and A X = X B to rounding.
    assert float(jnp.abs(exact.H_true - exact.H_cmd).max()) < 1e-9
    ang, dist = se3.distance(exact.A_train @ X, X @ exact.B_train)
    assert float(dist.max()) < 1e-9 and float(ang.max()) < 1e-11
    _, reach = se3.distance(real.H_cmd, real.H_true)
    assert 0.05 < float(reach.mean()) < 5.0  # sub-mm to mm: geometry errors of 0.3 mm
    # Non-rigid: the commanded motion is not X B X^-1, by a pose-dependent amount.
    _, d_real = se3.distance(real.A_train @ X, X @ real.B_train)
    assert float(d_real.mean()) > 1e-2 and float(d_real.std()) > 1e-3


def test_camera_noise_magnitude(sets):
    exact, real = sets
    d = parallel_robot_dataset(
        jax.random.PRNGKey(4),
        n_positions=6,
        n_attitudes=5,
        test_fraction=0.2,
        nonrigid_scale=0.0,
        camera_noise=(1e-4, 0.05),
    )
    # Right-perturbation noise per pose; 90 samples per group, so the sd is known to ~8 %.
    delta = np.asarray(se3.local(d.C_true, d.C))
    assert abs(np.sqrt(np.mean(delta[:, :3] ** 2)) / 1e-4 - 1) < 0.3
    assert abs(np.sqrt(np.mean(delta[:, 3:] ** 2)) / 0.05 - 1) < 0.3
    # Without noise and errors, measured = true camera poses; the systematic error is pose
    # dependent.
    assert float(jnp.abs(exact.C - exact.C_true).max()) < 1e-9
    bias = np.asarray(se3.local(real.C_true, real.C))
    assert bias[:, 3:].std(0).max() > 1e-3


def test_validation():
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="strokes"):
        parallel_robot_dataset(key, box=(200.0, 30.0, 30.0), n_positions=4, n_attitudes=5)
    with pytest.raises(ValueError, match="test_fraction"):
        parallel_robot_dataset(key, test_fraction=1.5)
    with pytest.raises(ValueError, match="too few"):
        parallel_robot_dataset(key, n_positions=2, n_attitudes=2)
    with pytest.raises(ValueError, match="nonrigid_scale"):
        parallel_robot_dataset(key, nonrigid_scale=-1.0)
