"""Saving and loading trained PECNN models (equinox leaf serialisation behind a JSON header)."""

from __future__ import annotations

import json
import os

import equinox as eqx
import jax
import jax.numpy as jnp

from ._pecnn import PECNN, PECNNEnsemble

__all__ = ["save_pecnn", "load_pecnn"]

_ACTIVATIONS = {"relu": jax.nn.relu, "tanh": jnp.tanh, "gelu": jax.nn.gelu, "silu": jax.nn.silu}


def _hyper(m: PECNN) -> dict:
    act = {v: k for k, v in _ACTIVATIONS.items()}.get(m.activation)
    if act is None:
        raise ValueError(
            f"save_pecnn: cannot save a custom activation {m.activation!r}; use one of "
            f"{sorted(_ACTIVATIONS)}"
        )
    return {
        "kernel_size": int(m.conv1.kernel_size[0]),
        "channels": [int(m.conv1.out_channels), int(m.conv2.out_channels)],
        "fc_widths": [int(fc.out_features) for fc in m.fcs[:-1]],
        "pool": m.pool,
        "pool_size": m.pool_size,
        "activation": act,
        "linear_skip": m.skip is not None,
        "dtype": jnp.dtype(m.dtype).name,
    }


def save_pecnn(path: str | os.PathLike, model: PECNN | PECNNEnsemble) -> None:
    """Write ``model`` (weights and normalisation) to ``path``: one JSON line of hyperparameters,
    then equinox's serialised leaves."""
    if isinstance(model, PECNNEnsemble):
        header = {"format": "jaxcal-pecnn-1", "ensemble": model.size, **_hyper(model.member(0))}
    elif isinstance(model, PECNN):
        header = {"format": "jaxcal-pecnn-1", "ensemble": 0, **_hyper(model)}
    else:
        raise ValueError(
            f"save_pecnn: expected a PECNN or PECNNEnsemble, got {type(model).__name__}"
        )
    with open(path, "wb") as f:
        f.write((json.dumps(header) + "\n").encode())
        eqx.tree_serialise_leaves(f, model)


@eqx.filter_jit
def _skeleton(k, kw):
    make = lambda key: PECNN(key, **dict(kw))  # noqa: E731
    if k:
        return PECNNEnsemble(eqx.filter_vmap(make)(jax.random.split(jax.random.PRNGKey(0), k)))
    return make(jax.random.PRNGKey(0))


def load_pecnn(path: str | os.PathLike) -> PECNN | PECNNEnsemble:
    """Read a model written by :func:`save_pecnn`."""
    with open(path, "rb") as f:
        try:
            header = json.loads(f.readline().decode())
        except (UnicodeDecodeError, json.JSONDecodeError):
            raise ValueError(f"load_pecnn: {path} is not a saved PECNN (bad header)") from None
        if header.get("format") != "jaxcal-pecnn-1":
            raise ValueError(f"load_pecnn: {path} has unknown format {header.get('format')!r}")
        k = int(header.pop("ensemble"))
        header.pop("format")
        kw = dict(
            header,
            channels=tuple(header["channels"]),
            fc_widths=tuple(header["fc_widths"]),
            activation=_ACTIVATIONS[header["activation"]],
            dtype=jnp.dtype(header["dtype"]),
        )
        skeleton = _skeleton(k, tuple(sorted(kw.items())))
        return eqx.tree_deserialise_leaves(f, skeleton)
