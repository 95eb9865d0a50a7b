"""Training PECNN: optax Adam, jitted epochs of mini-batches, validation split, early stopping, and
a vmapped ensemble over initialisations."""

from __future__ import annotations

import sys
import time
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .. import _checks
from ._features import pose_to_vector
from ._pecnn import PECNN, Normalisation, PECNNEnsemble

__all__ = ["PECNNFit", "fit_pecnn"]


class PECNNFit(NamedTuple):
    """Result of :func:`fit_pecnn`.

    ``model``: a :class:`PECNN` (``n_models == 1``) or :class:`PECNNEnsemble`, with the weights of
    the epoch of lowest validation loss (the last epoch when there is no validation set).
    ``train_loss``/``val_loss``: ``(K, epochs_run)`` improved-MSE (normalised units) per member and
    epoch (``val_loss`` NaN without validation). ``best_epoch``: ``(K,)``.
    ``train_idx``/``val_idx``: the pairs used for each. ``train_time_s``: wall time of the training
    loop incl. compilation.
    """

    model: PECNN | PECNNEnsemble
    train_loss: np.ndarray
    val_loss: np.ndarray
    best_epoch: np.ndarray
    epochs_run: int
    train_idx: np.ndarray
    val_idx: np.ndarray
    train_time_s: float


def _as_vectors(name, M):
    shape = np.shape(M)
    if len(shape) == 3 and shape[1:] == (4, 4):
        _checks.check_poses(name, M)
        return pose_to_vector(jnp.asarray(M, jnp.float64))
    if len(shape) == 2 and shape[1] == 6:
        _checks.check_finite(name, M)
        return jnp.asarray(M, jnp.float64)
    raise ValueError(f"{name}: expected motions (N, 4, 4) or 6-vectors (N, 6), got {tuple(shape)}")


def _loss(model: PECNN, z, y):
    # Improved MSE: plain MSE in the normalised output space (see Normalisation).
    pred = jax.vmap(model.network)(z)
    return jnp.mean((pred - y) ** 2)


@eqx.filter_jit
def _init_models(keys, norm, linear_skip, dtype, kwargs):
    return eqx.filter_vmap(
        lambda k: PECNN(k, norm=norm, linear_skip=linear_skip, dtype=dtype, **dict(kwargs))
    )(keys)


@eqx.filter_jit
def _opt_init(params):
    # Adam's state does not depend on the learning rate, which is passed to each epoch instead.
    return eqx.filter_vmap(optax.adam(1.0).init)(params)


def _member_epoch(p, s, best_p, best_v, since, k, epoch, static, data, lr, n_batches, bs, has_val):
    zx_tr, zy_tr, zx_va, zy_va = data
    optim = optax.adam(lr)
    n_train = zx_tr.shape[0]
    idx = jax.random.permutation(jax.random.fold_in(k, epoch), n_train)[: n_batches * bs].reshape(
        n_batches, bs
    )

    def step(carry, batch):
        p, s = carry
        loss, g = eqx.filter_value_and_grad(
            lambda q: _loss(eqx.combine(q, static), zx_tr[batch], zy_tr[batch])
        )(p)
        updates, s = optim.update(g, s, p)
        return (eqx.apply_updates(p, updates), s), loss

    (p, s), _ = jax.lax.scan(step, (p, s), idx)
    m = eqx.combine(p, static)
    train = _loss(m, zx_tr, zy_tr)
    val = _loss(m, zx_va, zy_va) if has_val else jnp.asarray(jnp.nan, train.dtype)
    better = (val < best_v) if has_val else jnp.asarray(True)
    best_p = jax.tree_util.tree_map(lambda new, old: jnp.where(better, new, old), p, best_p)
    best_v = jnp.where(better, val, best_v) if has_val else best_v
    since = jnp.where(better, 0, since + 1)
    return p, s, best_p, best_v, since, train, val


@eqx.filter_jit
def _epoch(
    params, opt_state, best_p, best_v, since, keys, epoch, static, data, lr, n_batches, bs, has_val
):
    # One epoch for every member at once; `static` holds the (stacked) normalisation, so it is
    # vmapped too. Module level, so repeated fits with equal shapes reuse the compiled code.
    fn = lambda *a: _member_epoch(*a, n_batches, bs, has_val)  # noqa: E731
    return eqx.filter_vmap(fn, in_axes=(0, 0, 0, 0, 0, 0, None, 0, None, None))(
        params, opt_state, best_p, best_v, since, keys, epoch, static, data, lr
    )


class _Progress:
    def __init__(self, total, enabled):
        self.total, self.enabled, self.t0 = total, enabled, time.perf_counter()

    def update(self, epoch, train, val):
        if not self.enabled:
            return
        frac = epoch / self.total
        bar = "#" * int(24 * frac) + "." * (24 - int(24 * frac))
        val_s = "" if not np.isfinite(val) else f" val {val:.3e}"
        sys.stderr.write(
            f"\rPECNN [{bar}] epoch {epoch}/{self.total} loss {train:.3e}{val_s} "
            f"{time.perf_counter() - self.t0:.1f}s"
        )
        sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def fit_pecnn(
    B,
    A,
    key: jax.Array,
    epochs: int = 100,
    *,
    batch_size: int = 32,
    learning_rate: float = 1e-3,
    val_fraction: float = 0.1,
    patience: int | None = None,
    n_models: int = 1,
    split_key: jax.Array | None = None,
    linear_skip: bool = False,
    dtype=jnp.float32,
    progress: bool | None = None,
    **model_kwargs,
) -> PECNNFit:
    """Train PECNN to map camera motions ``B`` to robot motions ``A`` (``A = f(B)``, no explicit X).

    ``B``, ``A``: ``(N, 4, 4)`` motion pairs (lengths in the data's unit, e.g. mm) or ``(N, 6)``
    vectors ``[rotvec (rad), t]``. A fraction ``val_fraction`` of the pairs (drawn with
    ``split_key``, default ``key``) is held out for validation; normalisation is fitted on the rest
    and stored in the model. Adam (``learning_rate``, the paper's 1e-3) on shuffled mini-batches of
    ``batch_size`` (the last incomplete batch of each epoch is dropped; a fresh shuffle every
    epoch), ``epochs`` epochs, each a single jitted call. ``patience``: stop once no member's
    validation loss improved for that many epochs. ``n_models > 1`` trains an ensemble under
    ``jax.vmap``: member ``i`` uses the key ``jax.random.split(key, n_models)[i]`` and gives exactly
    what ``fit_pecnn(..., key=that key, split_key=key)`` gives alone. ``linear_skip`` adds an affine
    skip path started at the least-squares fit with a zero output layer (not in the paper).
    ``progress``: a carriage-return progress line on stderr (default: only when stderr is a
    terminal). Other keyword arguments go to :class:`PECNN`.

    ``dtype``: the network's weights and arithmetic (float32 default; normalisation and the pose
    conversions stay float64). Loss: MSE of the group-normalised outputs (see
    :class:`Normalisation`).
    """
    epochs = _checks.check_int("fit_pecnn: epochs", epochs, 1)
    _checks.check_positive("fit_pecnn: learning_rate", learning_rate)
    try:
        dt = jnp.dtype(dtype)
    except TypeError:
        raise TypeError(f"fit_pecnn: dtype must be a float dtype, got {dtype!r}") from None
    if not jnp.issubdtype(dt, jnp.floating):
        raise TypeError(f"fit_pecnn: dtype must be a float dtype (e.g. float32), got {dt}")
    xb = _as_vectors("B", B)
    ya = _as_vectors("A", A)
    if xb.shape[0] != ya.shape[0]:
        raise ValueError(
            f"B and A must hold the same number of pairs, got {xb.shape[0]} and {ya.shape[0]}"
        )
    n = xb.shape[0]
    if epochs < 1 or n_models < 1 or batch_size < 1:
        raise ValueError("fit_pecnn: epochs, n_models and batch_size must be >= 1")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"fit_pecnn: val_fraction must be in [0, 1), got {val_fraction}")
    n_val = int(round(n * val_fraction))
    if val_fraction > 0 and n_val < 1:
        n_val = 1
    n_train = n - n_val
    if n_train < 8:
        raise ValueError(
            f"fit_pecnn: need at least 8 training pairs after the validation split, got {n_train}"
        )
    if patience is not None and (patience < 1 or n_val == 0):
        raise ValueError("fit_pecnn: early stopping needs patience >= 1 and a validation set")

    split_key = key if split_key is None else split_key
    perm = np.asarray(jax.random.permutation(split_key, n))
    val_idx, train_idx = np.sort(perm[:n_val]), np.sort(perm[n_val:])
    norm = Normalisation.fit(xb[train_idx], ya[train_idx])
    zx = (xb - norm.in_mean) / norm.in_scale
    zy = (ya - norm.out_mean) / norm.out_scale
    zx_tr, zy_tr = zx[train_idx].astype(dtype), zy[train_idx].astype(dtype)
    zx_va, zy_va = zx[val_idx].astype(dtype), zy[val_idx].astype(dtype)

    member_keys = key[None] if n_models == 1 else jax.random.split(key, n_models)
    init_keys, data_keys = jax.vmap(lambda k: jax.random.split(k, 2))(member_keys).swapaxes(0, 1)
    models = _init_models(init_keys, norm, linear_skip, dtype, tuple(sorted(model_kwargs.items())))
    if linear_skip:
        # Least-squares affine map in normalised space, [zx, 1] W ~ zy; zero output layer, so the
        # model starts exactly at the affine fit and the CNN learns the rest.
        design = jnp.concatenate([zx[train_idx], jnp.ones((n_train, 1))], axis=1)
        W = jnp.linalg.lstsq(design, zy[train_idx])[0]
        k = n_models
        models = eqx.tree_at(
            lambda m: (m.skip.weight, m.skip.bias, m.fcs[-1].weight),
            models,
            (
                jnp.broadcast_to(W[:6].T, (k, 6, 6)).astype(dtype),
                jnp.broadcast_to(W[6], (k, 6)).astype(dtype),
                jnp.zeros_like(models.fcs[-1].weight),
            ),
        )
    # Train everything but the normalisation.
    spec = jax.tree_util.tree_map(eqx.is_inexact_array, models)
    spec = eqx.tree_at(
        lambda m: m.norm, spec, replace_fn=lambda s: jax.tree_util.tree_map(lambda _: False, s)
    )
    params, static = eqx.partition(models, spec)
    opt_state = _opt_init(params)
    bs = min(batch_size, n_train)
    n_batches = n_train // bs
    has_val = n_val > 0
    lr = jnp.asarray(learning_rate, dtype)

    # `static` still holds the (stacked) normalisation arrays: it is vmapped along with the params.
    best_p = params
    best_v = jnp.full((n_models,), jnp.inf, dtype)
    best_epoch = np.zeros(n_models, int)
    since = jnp.zeros((n_models,), jnp.int32)
    train_hist, val_hist = [], []
    show = sys.stderr.isatty() if progress is None else bool(progress)
    bar = _Progress(epochs, show)
    t0 = time.perf_counter()
    epochs_run = 0
    for epoch in range(epochs):
        params, opt_state, best_p, best_v, since, tr, va = _epoch(
            params,
            opt_state,
            best_p,
            best_v,
            since,
            data_keys,
            jnp.asarray(epoch),
            static,
            (zx_tr, zy_tr, zx_va, zy_va),
            lr,
            n_batches,
            bs,
            has_val,
        )
        tr, va, since_np = np.asarray(tr), np.asarray(va), np.asarray(since)
        best_epoch = np.where(since_np == 0, epoch, best_epoch)
        train_hist.append(tr)
        val_hist.append(va)
        epochs_run = epoch + 1
        bar.update(epochs_run, float(tr.mean()), float(va.mean()))
        if patience is not None and (since_np >= patience).all():
            break
    bar.close()
    jax.block_until_ready(best_p)
    elapsed = time.perf_counter() - t0

    trained = eqx.combine(best_p, static)
    model = PECNNEnsemble(trained) if n_models > 1 else PECNNEnsemble(trained).member(0)
    return PECNNFit(
        model,
        np.stack(train_hist, 1),
        np.stack(val_hist, 1),
        best_epoch,
        epochs_run,
        train_idx,
        val_idx,
        elapsed,
    )
