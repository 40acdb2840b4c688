"""Reading torch state dicts into :class:`~cpjax.agents.importers.policy.TorchStack` layers."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.agents.importers.policy import ImportedPolicy, conv_params, dense_params
from cpjax.checkpoint import CheckpointError
from cpjax.types import Env, Params

__all__ = ["ImporterError", "mlp_chain", "dense_chain", "cnn_stack", "check_env", "file_sha256"]

NATURE_CNN = ((32, 8, 4), (64, 4, 2), (64, 3, 1))  # (features, kernel, stride): Mnih et al. 2015


class ImporterError(CheckpointError):
    """A file that is not an agent cpjax imports, or does not fit the env it is meant for."""


def _indices(state: dict, prefix: str) -> list[int]:
    pat = re.compile(re.escape(prefix) + r"(\d+)\.weight$")
    return sorted(int(m.group(1)) for k in state if (m := pat.match(k)))


def mlp_chain(state: dict, prefix: str, act: str) -> list:
    """``nn.Sequential(Linear, act, Linear, act, ...)`` under ``prefix`` (possibly empty)."""
    return [(dense_params(state[f"{prefix}{i}.weight"], state[f"{prefix}{i}.bias"]), (len(state[f"{prefix}{i}.bias"]), act))
            for i in _indices(state, prefix)]


def dense_chain(state: dict, prefix: str, name: str, act: str = "none", last: str = "none") -> list:
    """One ``Linear`` at ``prefix`` (``prefix + "weight"``), or a ``Sequential`` of them whose last layer
    is followed by ``last`` and the others by ``act``."""
    if f"{prefix}weight" in state:
        return [(dense_params(state[f"{prefix}weight"], state[f"{prefix}bias"]), (len(state[f"{prefix}bias"]), last))]
    idx = _indices(state, prefix)
    if not idx:
        raise ImporterError(f"{name}: no layer {prefix}* in the state dict")
    chain = mlp_chain(state, prefix, act)
    chain[-1] = (chain[-1][0], (chain[-1][1][0], last))
    return chain


def cnn_stack(state: dict, prefix: str, name: str) -> list:
    """NatureCNN's three convolutions under ``prefix`` (``Sequential`` indices 0, 2, 4).  A state dict
    holds no strides, so the kernels must be NatureCNN's (8, 4, 3), whose strides are (4, 2, 1)."""
    idx = [i for i in _indices(state, prefix) if state[f"{prefix}{i}.weight"].ndim == 4]
    ws = [state[f"{prefix}{i}.weight"] for i in idx]
    kernels = tuple(int(w.shape[-1]) for w in ws)
    if len(ws) != 3 or kernels != tuple(k for _, k, _ in NATURE_CNN):
        raise ImporterError(f"{name}: the convolutions at {prefix}* (kernels {kernels}) are not NatureCNN's (8, 4, 3)")
    return [(conv_params(w, state[f"{prefix}{i}.bias"]), (int(w.shape[0]), k, s))
            for i, w, (_, k, s) in zip(idx, ws, NATURE_CNN)]


def check_env(policy: ImportedPolicy, params: Params, env: Env | None, name: str) -> None:
    """A forward pass of shapes alone (the layers chain up), then ``env``'s observation size and action space."""
    obs_dim = int(np.prod(policy.obs_shape))
    try:
        out = jax.eval_shape(policy.raw, params, jnp.zeros((obs_dim,)))
    except Exception as e:  # a layer whose input size does not chain with the previous one
        raise ImporterError(f"{name}: the layers do not chain for observation shape {policy.obs_shape} "
                            f"({type(e).__name__}: {str(e).splitlines()[0][:160]})") from None
    sp = policy.action_space
    want = sp.n if sp.discrete else sp.act_dim
    if out.shape != (want,):
        raise ImporterError(f"{name}: the network outputs {out.shape}, the action space {sp!r} needs ({want},)")
    if "log_std" in params and np.shape(params["log_std"]) != (want,):
        raise ImporterError(f"{name}: log_std has shape {np.shape(params['log_std'])}, expected ({want},)")
    if policy.normalized and np.shape(params["obs_norm"]["mean"]) != (obs_dim,):
        raise ImporterError(f"{name}: the normalisation statistics have shape {np.shape(params['obs_norm']['mean'])}, "
                            f"the observation {policy.obs_shape}")
    if env is None:
        return
    if env.obs_dim != obs_dim:
        raise ImporterError(f"{name}: the agent observes {policy.obs_shape} ({obs_dim} values), env {env.name!r} "
                            f"gives obs_dim={env.obs_dim}")
    if env.action_space != sp:
        raise ImporterError(f"{name}: the agent acts in {sp!r}, env {env.name!r} in {env.action_space!r}")


def file_sha256(*paths: str | Path | None) -> str:
    """sha256 of the files (in order; ``None`` skipped): the identity of an imported victim."""
    h = hashlib.sha256()
    for p in paths:
        if p is not None:
            h.update(Path(p).read_bytes())
    return h.hexdigest()[:16]
