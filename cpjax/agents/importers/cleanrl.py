"""CleanRL agents (``torch.save(agent.state_dict(), "x.cleanrl_model")``) as cpjax victims, without torch.

    policy, params, manifest = load_cleanrl("ppo_continuous_action.cleanrl_model", env)

The file is read through :mod:`cpjax.agents.importers.torchfile`'s allow-list (tensors only) and the
network recognised by its parameter names, as CleanRL's scripts define them:

* ``ppo_continuous_action.py``: ``actor_mean`` (tanh MLP) + ``actor_logstd``; Gaussian, the action is
  the mean clipped into ``env``'s box (CleanRL's ``ClipAction`` wrapper);
* ``ppo.py``: ``actor`` (tanh MLP); categorical, the logits;
* ``ppo_atari.py``: ``network`` (NatureCNN + a ReLU layer) + ``actor``; the logits of ``[4, 84, 84]``
  frames (raw 0..255, divided by 255 inside, as CleanRL's ``x / 255.0``);
* ``dqn.py`` / ``dqn_atari.py``: ``network`` (ReLU MLP, or NatureCNN + MLP); the Q-values as logits;
* ``td3_continuous_action.py`` / ``ddpg_continuous_action.py`` / ``sac_continuous_action.py``: the
  ``Actor`` (``fc1``, ``fc2``, ``fc_mu`` or ``fc_mean``, ``action_scale``, ``action_bias``; saved alone
  or as the first element of CleanRL's ``(actor, qf1, ...)`` tuple); deterministic, ``tanh`` times
  the scale plus the bias, which must be ``env``'s box.

CleanRL's ``NormalizeObservation`` statistics are not in its model file: pass them as ``obs_norm``
(a ``.npz`` or dict with ``mean``, ``var`` and optionally ``clip`` (CleanRL: 10) and ``epsilon``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.agents.importers.common import ImporterError, check_env, cnn_stack, dense_chain, file_sha256, mlp_chain
from cpjax.agents.importers.policy import ImportedPolicy, TorchStack, obs_norm_params
from cpjax.agents.importers.torchfile import read_torch
from cpjax.types import BoxSpace, DiscreteSpace, Env, Params

__all__ = ["load_cleanrl"]

SUPPORTED = "ppo_continuous_action, ppo, ppo_atari, dqn, dqn_atari, td3/ddpg/sac_continuous_action"


def _norm(obs_norm: Any, name: str) -> dict | None:
    if obs_norm is None:
        return None
    if isinstance(obs_norm, (str, Path)):
        with np.load(obs_norm, allow_pickle=False) as z:
            obs_norm = {k: z[k] for k in z.files}
    try:
        return {"mean": np.asarray(obs_norm["mean"], np.float64), "var": np.asarray(obs_norm["var"], np.float64),
                "clip": float(obs_norm.get("clip", 10.0)), "epsilon": float(obs_norm.get("epsilon", 1e-8))}
    except KeyError as e:
        raise ImporterError(f"{name}: obs_norm needs 'mean' and 'var' (missing {e})") from None


def _build(state: dict, name: str):
    """(head, convs, dense, extra, action space or None, in_shape)."""
    two_d = lambda k: state[k].ndim == 2  # noqa: E731
    if "actor_mean.0.weight" in state and "actor_logstd" in state:
        dense = mlp_chain(state, "actor_mean.", "tanh")
        dense[-1] = (dense[-1][0], (dense[-1][1][0], "none"))
        return "gaussian", [], dense, {"log_std": state["actor_logstd"].reshape(-1)}, None, (state["actor_mean.0.weight"].shape[1],)
    if "network.0.weight" in state and state["network.0.weight"].ndim == 4:  # ppo_atari / dqn_atari
        convs = cnn_stack(state, "network.", name)
        rest = [i for i in sorted({int(k.split(".")[1]) for k in state if k.startswith("network.")}) if i > 4]
        feats = [(lay, (f, "relu")) for lay, (f, _) in (dense_chain(state, f"network.{i}.", name)[0] for i in rest)]
        in_shape = (int(state["network.0.weight"].shape[1]), 84, 84)
        if "actor.weight" in state:  # ppo_atari: network ends in ReLU, then the actor head
            return "logits", convs, feats + dense_chain(state, "actor.", name), {}, None, in_shape
        feats[-1] = (feats[-1][0], (feats[-1][1][0], "none"))  # dqn_atari: the last layer is the Q head
        return "logits", convs, feats, {}, None, in_shape
    if "actor.0.weight" in state and two_d("actor.0.weight"):  # ppo.py
        return "logits", [], dense_chain(state, "actor.", name, "tanh"), {}, None, (state["actor.0.weight"].shape[1],)
    if "network.0.weight" in state and two_d("network.0.weight") and "actor.weight" not in state:  # dqn.py
        return "logits", [], dense_chain(state, "network.", name, "relu"), {}, None, (state["network.0.weight"].shape[1],)
    mu = "fc_mu" if "fc_mu.weight" in state else "fc_mean" if "fc_mean.weight" in state else None
    if mu and "fc1.weight" in state and "action_scale" in state:  # td3 / ddpg / sac actor
        scale, bias = state["action_scale"].reshape(-1), state["action_bias"].reshape(-1)
        low, high = bias - scale, bias + scale
        if np.ptp(low) or np.ptp(high):
            raise ImporterError(f"{name}: the actor's box (low {low.tolist()}, high {high.tolist()}) is not one "
                                "low and high for every dimension (cpjax's BoxSpace)")
        dense = [dense_chain(state, f"{k}.", name, last="relu")[0] for k in ("fc1", "fc2")]
        dense += dense_chain(state, f"{mu}.", name, last="tanh")
        space = BoxSpace(len(scale), float(low[0]), float(high[0]))
        return "squashed", [], dense, {}, space, (state["fc1.weight"].shape[1],)
    raise ImporterError(f"{name}: not a CleanRL agent cpjax imports (keys {', '.join(list(state)[:4])}, ...); "
                        f"supported: {SUPPORTED}")


def load_cleanrl(path: str | Path, env: Env | None = None, obs_norm: Any = None
                 ) -> tuple[ImportedPolicy, Params, dict]:
    """A CleanRL agent as ``(policy, params, manifest)``; ``policy`` satisfies ``cpjax.types.Policy``.

    Args:
      path: the ``.cleanrl_model`` file.
      env: the cpjax env it will act in (checked; a Gaussian agent takes its box from it, as the file has none).
      obs_norm: ``NormalizeObservation`` statistics (``.npz`` path or dict: ``mean``, ``var``, ``clip``, ``epsilon``).
    Raises:
      CheckpointError: not a CleanRL agent, a file that would run code (``UnsafeFileError``), or one
        that does not fit ``env``.
    """
    name = str(path)
    obj = read_torch(path)
    state = obj[0] if isinstance(obj, tuple) and obj else obj  # td3/ddpg/sac: (actor, qf1[, qf2])
    if not isinstance(state, dict) or not all(isinstance(v, np.ndarray) for v in state.values()):
        raise ImporterError(f"{name}: not a state_dict (a dict of tensors) or a tuple starting with one")
    head, convs, dense, extra, space, in_shape = _build(state, name)
    out = dense[-1][1][0]
    if space is None:
        if head == "logits":
            space = DiscreteSpace(out)
        elif env is None or env.action_space.discrete:
            raise ImporterError(f"{name}: a Gaussian CleanRL agent holds no action bounds: pass the Box env it acts in")
        else:
            space = env.action_space
    params: dict[str, Any] = {"net": {**{f"conv_{i}": p for i, (p, _) in enumerate(convs)},
                                      **{f"dense_{i}": p for i, (p, _) in enumerate(dense)}}, **extra}
    norm = _norm(obs_norm, name)
    if norm:
        params["obs_norm"] = obs_norm_params(norm["mean"], norm["var"], norm["epsilon"])
    module = TorchStack(tuple(int(s) for s in in_shape), tuple(c for _, c in convs), tuple(d for _, d in dense))
    policy = ImportedPolicy(module, space, head, normalized=norm is not None, pixel_scale=1 / 255 if convs else 1.0,
                            clip_obs=norm["clip"] if norm else math.inf)
    check_env(policy, params, env, name)
    manifest = {"kind": "victim", "source": "cleanrl", "file": name, "sha256": file_sha256(path), "head": head,
                "obs_shape": list(policy.obs_shape), **({"env": env.name} if env is not None else {})}
    return policy, params, manifest
