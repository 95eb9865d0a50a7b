"""PECNN: architecture, training, ensembles, float32 vs float64, save/load, validation."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.learn import (
    PECNN,
    PECNNEnsemble,
    fit_pecnn,
    load_pecnn,
    param_count,
    pose_to_vector,
    save_pecnn,
)
from jaxcal.lie import se3


@functools.partial(jax.jit, static_argnums=1)
def _rigid_pairs(key, n, X):
    # Motions of a small-range platform (angles <= ~6 deg, translations <= 25 mm) and A = X B X^-1.
    B = se3.random(key, (n,), translation_scale=25.0, max_angle=0.1)
    return B, X @ B @ se3.inverse(X)


X_TRUE = se3.from_rt(
    jc.lie.so3.exp_matrix(jnp.array([0.3, -0.2, 0.5])), jnp.array([40.0, -20.0, 60.0])
)


@pytest.fixture(scope="module")
def data():
    B, A = _rigid_pairs(jax.random.PRNGKey(11), 96, X_TRUE)
    Bt, At = _rigid_pairs(jax.random.PRNGKey(12), 64, X_TRUE)
    return B, A, Bt, At


def test_layer_shapes_and_parameter_count():
    m = PECNN(jax.random.PRNGKey(0))
    assert m.conv1.weight.shape == (6, 1, 3) and m.conv2.weight.shape == (16, 6, 3)
    # Pool 2 halves the length-6 sequence: 16 channels x 3 = 48 features into the FC stack.
    assert [fc.weight.shape for fc in m.fcs] == [(120, 48), (84, 120), (6, 84)]
    expected = (
        (6 * 1 * 3 + 6) + (16 * 6 * 3 + 16) + (48 * 120 + 120) + (120 * 84 + 84) + (84 * 6 + 6)
    )
    assert param_count(m) == expected == 16882
    h1 = m.conv1(jnp.ones((1, 6), m.dtype))
    assert h1.shape == (6, 6) and m.conv2(h1).shape == (16, 6)
    # The network's patch-matmul convolution equals equinox's own Conv1d.
    from jaxcal.learn._pecnn import _conv

    x = jax.random.normal(jax.random.PRNGKey(1), (6, 6), m.dtype)
    np.testing.assert_allclose(_conv(m.conv2, x), m.conv2(x), rtol=1e-5, atol=1e-5)
    m5 = PECNN(jax.random.PRNGKey(2), kernel_size=5, dtype=jnp.float64)
    x = jax.random.normal(jax.random.PRNGKey(1), (6, 6), jnp.float64)
    np.testing.assert_allclose(_conv(m5.conv2, x), m5.conv2(x), rtol=1e-12, atol=1e-12)
    assert m(jnp.arange(6.0)).shape == (6,)
    # Kaiming normal: sd sqrt(2 / fan_in) (5760 weights: sampling error of the sd ~1 %), zero
    # biases.
    w = np.asarray(m.fcs[0].weight, np.float64)
    assert abs(w.std() / np.sqrt(2.0 / 48) - 1.0) < 0.05
    assert np.all(np.asarray(m.fcs[0].bias) == 0)
    assert param_count(PECNN(jax.random.PRNGKey(0), linear_skip=True)) == expected + 42
    assert (
        param_count(PECNN(jax.random.PRNGKey(0), pool="none", fc_widths=()))
        == 24 + 304 + 96 * 6 + 6
    )


def test_training_reduces_loss_and_learns_rigid_map(data):
    B, A, Bt, At = data
    fit = fit_pecnn(B, A, jax.random.PRNGKey(1), epochs=60, batch_size=16, val_fraction=0.0)
    assert fit.train_loss.shape == (1, 60) and np.all(np.isnan(fit.val_loss))
    assert fit.train_loss[0, -1] < fit.train_loss[0, 0] / 20
    # Held-out pairs: compare to the trivial predictor (the training-mean motion) and to ground
    # truth.
    _, err = se3.distance(fit.model.predict(Bt), At)
    trivial = np.linalg.norm(At[:, :3, 3] - A[:, :3, 3].mean(0), axis=-1).mean()
    # The plain CNN (no skip) generalises slowly from 96 pairs and 360 Adam steps: a loose bound.
    assert float(err.mean()) < 0.5 * trivial


def test_linear_skip_on_rigid_noise_free_data_is_accurate(data):
    B, A, Bt, At = data
    fit = fit_pecnn(
        B,
        A,
        jax.random.PRNGKey(2),
        epochs=30,
        batch_size=16,
        val_fraction=0.0,
        linear_skip=True,
        dtype=jnp.float64,
    )
    ang, err = se3.distance(fit.model.predict(Bt), At)
    # The rigid map is nearly affine in [rotvec, t] for small rotations: errors well under 1 % of 25
    # mm.
    assert float(err.mean()) < 0.1
    assert float(np.rad2deg(ang).mean()) < 0.05


def test_vmapped_ensemble_equals_separate_training(data):
    B, A, _, _ = data
    key = jax.random.PRNGKey(5)
    kw = dict(epochs=6, batch_size=16, val_fraction=0.25, dtype=jnp.float64)
    ens = fit_pecnn(B, A, key, n_models=3, **kw)
    assert isinstance(ens.model, PECNNEnsemble) and ens.model.size == 3
    for i, k in enumerate(jax.random.split(key, 3)):
        one = fit_pecnn(B, A, k, split_key=key, **kw)
        np.testing.assert_array_equal(one.val_idx, ens.val_idx)
        np.testing.assert_allclose(one.train_loss[0], ens.train_loss[i], rtol=1e-9)
        np.testing.assert_allclose(
            one.model.predict(B[:10]), ens.model.member(i).predict(B[:10]), rtol=1e-8, atol=1e-9
        )
    # Members differ (different initialisations), and the ensemble is their mean.
    outs = np.stack(
        [np.asarray(pose_to_vector(ens.model.member(i).predict(B[:10]))) for i in range(3)]
    )
    assert np.abs(outs[0] - outs[1]).max() > 1e-3
    mean, spread = ens.model.predict(B[:10], return_spread=True)
    np.testing.assert_allclose(pose_to_vector(mean), outs.mean(0), rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(spread, outs.std(0), rtol=1e-6, atol=1e-10)


def test_float32_training_tracks_float64(data):
    B, A, Bt, _ = data
    kw = dict(epochs=8, batch_size=16, val_fraction=0.0)
    f32 = fit_pecnn(B, A, jax.random.PRNGKey(3), dtype=jnp.float32, **kw)
    f64 = fit_pecnn(B, A, jax.random.PRNGKey(3), dtype=jnp.float64, **kw)
    assert f32.model.dtype == jnp.float32 and f64.model.dtype == jnp.float64
    np.testing.assert_allclose(f32.train_loss, f64.train_loss, rtol=1e-3)
    v32 = pose_to_vector(f32.model.predict(Bt))
    v64 = pose_to_vector(f64.model.predict(Bt))
    spread = np.asarray(pose_to_vector(Bt)).std(0)
    assert np.abs(np.asarray(v32 - v64)).max(0).max() < 1e-3 * spread.max()


def test_early_stopping_keeps_best_validation_epoch(data):
    B, A, _, _ = data
    fit = fit_pecnn(
        B,
        A,
        jax.random.PRNGKey(4),
        epochs=1000,
        batch_size=16,
        val_fraction=0.25,
        patience=5,
        dtype=jnp.float64,
    )
    assert fit.epochs_run < 1000
    best = int(fit.best_epoch[0])
    assert fit.val_loss[0, best] == fit.val_loss[0].min()
    assert fit.epochs_run == best + 1 + 5
    # The returned weights are those of the best epoch (recompute its validation loss
    # independently).
    m = fit.model
    zx = (pose_to_vector(B[fit.val_idx]) - m.norm.in_mean) / m.norm.in_scale
    zy = (pose_to_vector(A[fit.val_idx]) - m.norm.out_mean) / m.norm.out_scale
    val = float(np.mean((np.asarray(jax.vmap(m.network)(zx)) - zy) ** 2))
    np.testing.assert_allclose(val, fit.val_loss[0, best], rtol=1e-9)


def test_save_load_round_trip(tmp_path, data):
    B, A, Bt, _ = data
    single = fit_pecnn(B, A, jax.random.PRNGKey(6), epochs=2, batch_size=16, val_fraction=0.0).model
    ens = fit_pecnn(
        B,
        A,
        jax.random.PRNGKey(6),
        epochs=2,
        batch_size=16,
        val_fraction=0.25,
        n_models=3,
        dtype=jnp.float64,
    ).model
    # Untrained, non-default hyperparameters: the header must rebuild the same structure.
    odd = PECNN(
        jax.random.PRNGKey(8),
        activation=jnp.tanh,
        linear_skip=True,
        fc_widths=(32,),
        pool="avg",
        kernel_size=5,
        norm=single.norm,
        dtype=jnp.float64,
    )
    for name, m in (("one.eqx", single), ("ens.eqx", ens), ("odd.eqx", odd)):
        save_pecnn(tmp_path / name, m)
        back = load_pecnn(tmp_path / name)
        assert type(back) is type(m)
        np.testing.assert_array_equal(back.predict(Bt), m.predict(Bt))
    np.testing.assert_array_equal(
        load_pecnn(tmp_path / "one.eqx").norm.out_scale, single.norm.out_scale
    )
    (tmp_path / "bad").write_bytes(b"not a model\n")
    with pytest.raises(ValueError, match="bad header|unknown format"):
        load_pecnn(tmp_path / "bad")
    with pytest.raises(ValueError, match="custom activation"):
        save_pecnn(tmp_path / "x", PECNN(jax.random.PRNGKey(0), activation=lambda x: x))


def test_normalisation_is_stored_and_grouped(data, capsys):
    B, A, _, _ = data
    fit = fit_pecnn(
        B, A, jax.random.PRNGKey(7), epochs=2, batch_size=16, val_fraction=0.0, progress=True
    )
    err = capsys.readouterr().err
    assert err.startswith("\rPECNN [") and "epoch 2/2" in err and err.endswith("\n")
    fit_pecnn(
        B, A, jax.random.PRNGKey(7), epochs=1, batch_size=16, val_fraction=0.0, progress=False
    )
    assert capsys.readouterr().err == ""
    y = np.asarray(pose_to_vector(A))
    n = fit.model.norm
    np.testing.assert_allclose(n.out_mean, y.mean(0), rtol=1e-12)
    # One scale per group: rms spread of the 3 rotation and of the 3 translation channels.
    np.testing.assert_allclose(n.out_scale[:3], np.sqrt(y[:, :3].var(0).mean()), rtol=1e-12)
    np.testing.assert_allclose(n.out_scale[3:], np.sqrt(y[:, 3:].var(0).mean()), rtol=1e-12)
    np.testing.assert_allclose(n.in_scale, np.asarray(pose_to_vector(B)).std(0), rtol=1e-12)


def test_input_validation(data):
    B, A, _, _ = data
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="same number"):
        fit_pecnn(B, A[:-1], key, epochs=1)
    with pytest.raises(ValueError, match="NaN"):
        fit_pecnn(
            np.asarray(B).copy() * np.where(np.arange(96)[:, None, None] == 3, np.nan, 1.0),
            A,
            key,
            epochs=1,
        )
    with pytest.raises(ValueError, match="at least 8"):
        fit_pecnn(B[:8], A[:8], key, epochs=1)
    with pytest.raises(ValueError, match="expected motions"):
        fit_pecnn(np.zeros((20, 3)), A[:20], key, epochs=1)
    with pytest.raises(ValueError, match="not a rigid transform"):
        fit_pecnn(2.0 * np.asarray(B), A, key, epochs=1)
    with pytest.raises(ValueError, match="patience"):
        fit_pecnn(B, A, key, epochs=1, val_fraction=0.0, patience=3)
    with pytest.raises(ValueError, match="kernel_size"):
        PECNN(key, kernel_size=2)
    for lr in (float("nan"), -1.0, 0.0):
        with pytest.raises(ValueError, match="fit_pecnn: learning_rate must be positive"):
            fit_pecnn(B, A, key, epochs=1, learning_rate=lr)
    with pytest.raises(TypeError, match="fit_pecnn: epochs must be an integer"):
        fit_pecnn(B, A, key, epochs=2.5)
    with pytest.raises(ValueError, match="fit_pecnn: epochs must be an integer >= 1"):
        fit_pecnn(B, A, key, epochs=0)
    with pytest.raises(TypeError, match="fit_pecnn: dtype must be a float dtype"):
        fit_pecnn(B, A, key, epochs=1, dtype=jnp.int32)


def test_pose_to_vector_checks_shape_and_finiteness():
    with pytest.raises(ValueError, match=r"pose_to_vector: T: expected shape \(4, 4\)"):
        pose_to_vector(np.eye(3))
    with pytest.raises(ValueError, match="pose_to_vector: T: contains NaN"):
        pose_to_vector(np.full((4, 4), np.nan))


def test_predict_refuses_non_rigid_motions(data):
    B = np.asarray(data[0][:4]).copy()
    B[3, :3, 0] *= -1
    with pytest.raises(ValueError, match=r"PECNN.predict: B\[3\]: not a rigid transform"):
        PECNN(jax.random.PRNGKey(0)).predict(B)
