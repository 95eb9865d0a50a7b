"""PECNN: the 1-D pose-estimation CNN that maps a camera motion to a robot motion.

Architecture after K. Zhou et al., "Convolutional neural network-based pose mapping estimation as an
alternative to traditional hand-eye calibration", Rev. Sci. Instrum. 94(6), 2023: LeNet-like 1-D CNN
on the 1x6 pose change, Conv1d 1->6, Conv1d 6->16, pooling only before the fully connected layers, 6
outputs, Kaiming (He) initialisation. Kernel size, padding, activation and FC widths are not given
in the paper; they are arguments here (defaults: kernel 3 with "same" padding so the length-6
sequence survives, ReLU, max-pool 2, FC 48->120->84->6 as in LeNet-5).

The model carries its input/output normalisation, so ``model(b)`` maps a raw 6-vector
``[rotvec (rad), t (length unit)]`` of the camera motion to the raw 6-vector of the robot motion.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from .. import _checks
from ._features import pose_to_vector, vector_to_pose

__all__ = ["PECNN", "PECNNEnsemble", "Normalisation", "param_count"]


class Normalisation(eqx.Module):
    """Affine z-scoring stored with the model (float64, not trained).

    Inputs: per-channel mean and sd. Outputs: per-channel mean, and one scale for the 3 rotation and
    one for the 3 translation channels (the rms spread of each group). Mean squared error on outputs
    scaled this way is the "improved MSE" of the paper as we define it: rad and mm are balanced, but
    within each group the loss stays proportional to the squared *Euclidean* error (per-channel
    scaling would weight axes differently and distort the geometry of the error the method is judged
    by).
    """

    in_mean: Float[Array, " 6"]
    in_scale: Float[Array, " 6"]
    out_mean: Float[Array, " 6"]
    out_scale: Float[Array, " 6"]

    @classmethod
    def identity(cls) -> Normalisation:
        z, o = jnp.zeros(6, jnp.float64), jnp.ones(6, jnp.float64)
        return cls(z, o, z, o)

    @classmethod
    def fit(
        cls, x: Float[Array, "N 6"], y: Float[Array, "N 6"], floor: float = 1e-12
    ) -> Normalisation:
        x = jnp.asarray(x, jnp.float64)
        y = jnp.asarray(y, jnp.float64)
        in_mean = x.mean(0)
        in_scale = jnp.maximum(x.std(0), floor)
        out_mean = y.mean(0)
        var = y.var(0)
        group = jnp.sqrt(jnp.stack([var[:3].mean(), var[3:].mean()]))
        out_scale = jnp.maximum(jnp.repeat(group, 3), floor)
        return cls(in_mean, in_scale, out_mean, out_scale)


def _kaiming_layers(key, layers, dtype):
    """He et al. 2015 initialisation of every layer: ``W ~ N(0, 2 / fan_in)``, zero bias. ``layers``
    are shape-only skeletons (``eqx.filter_eval_shape``), so equinox's default initialisers never
    run and all weights come from one float64 draw (cheap to compile; float32 and float64 models
    start equal)."""
    sizes = [math.prod(layer.weight.shape) for layer in layers]
    z = jax.random.normal(key, (sum(sizes),), jnp.float64)
    out, start = [], 0
    for layer, size in zip(layers, sizes, strict=True):
        fan_in = math.prod(layer.weight.shape[1:])
        w = (z[start : start + size].reshape(layer.weight.shape) * math.sqrt(2.0 / fan_in)).astype(
            dtype
        )
        start += size
        out.append(
            eqx.tree_at(
                lambda m: (m.weight, m.bias), layer, (w, jnp.zeros(layer.bias.shape, dtype))
            )
        )
    return out


def _conv(layer: eqx.nn.Conv1d, x: Float[Array, "c L"]) -> Float[Array, "o L"]:
    # Same as ``layer(x)`` (cross-correlation, zero padding, stride 1) as one patch matmul: on a
    # length-6 sequence this is as fast and compiles ~30 % faster than a convolution whose weights
    # are vmapped.
    w = layer.weight
    p = layer.padding[0][0]
    L = x.shape[-1]
    xp = jnp.pad(x, ((0, 0), (p, p)))
    patches = jnp.stack([xp[:, j : j + L] for j in range(w.shape[-1])], axis=-1)  # (c, L, k)
    return jnp.einsum("oik,ilk->ol", w, patches) + layer.bias


class PECNN(eqx.Module):
    """Camera motion -> robot motion network (Zhou et al., PECNN). Call on one raw 6-vector
    ``[rotvec (rad), t]`` of a camera motion ``B``; returns the raw 6-vector of the robot motion
    ``A``. Use :meth:`predict` for ``(..., 4, 4)`` motions. Network weights are in ``dtype``
    (float32 by default: the inputs are z-scored, so float32 resolves ~1e-7 of the data's spread,
    far below the errors being learned); normalisation and the pose conversions run in float64.
    """

    conv1: eqx.nn.Conv1d
    conv2: eqx.nn.Conv1d
    fcs: tuple[eqx.nn.Linear, ...]
    skip: eqx.nn.Linear | None
    norm: Normalisation
    activation: Callable = eqx.field(static=True)
    pool: str = eqx.field(static=True)
    pool_size: int = eqx.field(static=True)

    def __init__(
        self,
        key: PRNGKeyArray,
        *,
        kernel_size: int = 3,
        channels: tuple[int, int] = (6, 16),
        fc_widths: tuple[int, ...] = (120, 84),
        pool: str = "max",
        pool_size: int = 2,
        activation: Callable = jax.nn.relu,
        linear_skip: bool = False,
        norm: Normalisation | None = None,
        dtype=jnp.float32,
    ):
        if kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(
                f"PECNN: kernel_size must be odd and >= 1 (same padding), got {kernel_size}"
            )
        if pool not in ("max", "avg", "none"):
            raise ValueError(f"PECNN: pool must be 'max', 'avg' or 'none', got {pool!r}")
        length = 6 if pool == "none" else 6 // pool_size
        if length < 1:
            raise ValueError(f"PECNN: pool_size {pool_size} leaves no sequence of length 6")
        pad = kernel_size // 2
        c1, c2 = channels
        widths = (c2 * length, *fc_widths, 6)
        shape = lambda cls, *a, **k: eqx.filter_eval_shape(cls, *a, key=key, dtype=dtype, **k)  # noqa: E731
        skeletons = [
            shape(eqx.nn.Conv1d, 1, c1, kernel_size, padding=pad),
            shape(eqx.nn.Conv1d, c1, c2, kernel_size, padding=pad),
        ]
        skeletons += [
            shape(eqx.nn.Linear, a, b) for a, b in zip(widths[:-1], widths[1:], strict=True)
        ]
        layers = _kaiming_layers(key, skeletons, dtype)
        self.conv1, self.conv2, self.fcs = layers[0], layers[1], tuple(layers[2:])
        # Optional affine skip (not in the paper): the CNN then learns the residual of a linear map;
        # zero here, ``fit_pecnn`` starts it at the least-squares affine fit.
        self.skip = (
            eqx.tree_at(
                lambda layer: (layer.weight, layer.bias),
                shape(eqx.nn.Linear, 6, 6),
                (jnp.zeros((6, 6), dtype), jnp.zeros(6, dtype)),
            )
            if linear_skip
            else None
        )
        self.norm = Normalisation.identity() if norm is None else norm
        self.activation = activation
        self.pool = pool
        self.pool_size = pool_size

    @property
    def dtype(self):
        return self.conv1.weight.dtype

    def network(self, z: Float[Array, " 6"]) -> Float[Array, " 6"]:
        """The CNN on a normalised input (no normalisation)."""
        h = self.activation(_conv(self.conv1, z[None, :]))  # (c1, 6)
        h = self.activation(_conv(self.conv2, h))  # (c2, 6)
        if self.pool != "none":
            n = (h.shape[-1] // self.pool_size) * self.pool_size
            h = h[:, :n].reshape(h.shape[0], -1, self.pool_size)
            h = h.max(-1) if self.pool == "max" else h.mean(-1)
        h = h.reshape(-1)
        for fc in self.fcs[:-1]:
            h = self.activation(fc(h))
        out = self.fcs[-1](h)
        if self.skip is not None:
            out = out + self.skip(z)
        return out

    def __call__(self, b: Float[ArrayLike, " 6"]) -> Float[Array, " 6"]:
        norm = jax.lax.stop_gradient(self.norm)
        z = ((jnp.asarray(b, jnp.float64) - norm.in_mean) / norm.in_scale).astype(self.dtype)
        return self.network(z).astype(jnp.float64) * norm.out_scale + norm.out_mean

    def predict(self, B: Float[ArrayLike, "... 4 4"]) -> Float[Array, "... 4 4"]:
        """Predicted robot motions ``A`` for camera motions ``B`` (``(..., 4, 4)``, same convention
        as the training pairs)."""
        _checks.check_poses("PECNN.predict: B", B)
        return _predict(self, jnp.asarray(B, jnp.float64))


class PECNNEnsemble(eqx.Module):
    """Several PECNNs trained from different initialisations, stacked on a leading axis of every
    array leaf (``models``). Calling it averages the members' raw outputs."""

    models: PECNN

    @property
    def size(self) -> int:
        return int(self.models.conv1.weight.shape[0])

    def member(self, i: int) -> PECNN:
        """The ``i``-th member as a plain :class:`PECNN`."""
        arrays, static = eqx.partition(self.models, eqx.is_array)
        return eqx.combine(jax.tree_util.tree_map(lambda a: a[i], arrays), static)

    def members_call(self, b: Float[ArrayLike, " 6"]) -> Float[Array, "K 6"]:
        return eqx.filter_vmap(lambda m: m(b))(self.models)

    def __call__(self, b: Float[ArrayLike, " 6"]) -> Float[Array, " 6"]:
        return self.members_call(b).mean(0)

    def predict(self, B: Float[ArrayLike, "... 4 4"], return_spread: bool = False):
        """Ensemble-mean robot motions for camera motions ``B`` (``(..., 4, 4)``); with
        ``return_spread`` also the members' sd of the 6-vector ``[rotvec (rad), t]`` (``(...,
        6)``)."""
        _checks.check_poses("PECNNEnsemble.predict: B", B)
        mean, spread = _predict_ensemble(self, jnp.asarray(B, jnp.float64))
        return (mean, spread) if return_spread else mean


@eqx.filter_jit
def _predict(model: PECNN, B):
    v = pose_to_vector(B)
    return vector_to_pose(jax.vmap(model)(v.reshape(-1, 6)).reshape(v.shape))


@eqx.filter_jit
def _predict_ensemble(model: PECNNEnsemble, B):
    v = pose_to_vector(B)
    outs = jax.vmap(model.members_call)(v.reshape(-1, 6))  # (N, K, 6)
    return vector_to_pose(outs.mean(1).reshape(v.shape)), outs.std(1).reshape(v.shape)


def param_count(model: PECNN | PECNNEnsemble) -> int:
    """Number of trainable network parameters of one model (normalisation excluded)."""
    if isinstance(model, PECNNEnsemble):
        model = model.member(0)
    net = eqx.tree_at(lambda m: m.norm, model, replace_fn=lambda _: None)
    return sum(
        int(a.size) for a in jax.tree_util.tree_leaves(eqx.filter(net, eqx.is_inexact_array))
    )
