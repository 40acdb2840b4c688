"""Stable-Baselines3 agents (``model.save(...)`` zip files) as cpjax victims, without torch.

    policy, params, manifest = load_sb3("ppo_cartpole.zip", env)                 # any cpjax Env
    policy, params, manifest = load_sb3("ppo_pendulum.zip", env, vecnormalize="vecnormalize.pkl")

What is read: the zip's ``data`` (JSON; its pickled ``:serialized:`` entries are never unpickled,
only the readable fields beside them: shapes, bounds, ``n``) and ``policy.pth`` (tensors only,
through :mod:`cpjax.agents.importers.torchfile`'s allow-list).  The network is rebuilt from the
tensors' names and shapes, so any ``net_arch`` imports; the activation is SB3's default for the
algorithm unless ``policy_kwargs`` names another (SB3 writes its name beside the pickled dict).  Supported:

* PPO / A2C ``MlpPolicy`` and ``CnnPolicy`` (NatureCNN) on Box actions (Gaussian, state-independent
  log-std; the action is the mean clipped into the box, as ``predict(deterministic=True)``) and on
  Discrete actions (categorical: the logits);
* TD3 / DDPG (the actor's tanh output mapped onto the box) and SAC (tanh of the actor's mean), MLP or CNN;
* DQN (the Q-values as the logits; the action is their argmax), MLP or CNN.

Not supported (refused with one line): gSDE, MultiDiscrete / MultiBinary / Dict spaces, recurrent
or custom feature extractors.  ``VecNormalize`` statistics saved with ``VecNormalize.save`` are
honoured (``vecnormalize=``): the observation is normalised and clipped inside the policy, so an
attack perturbs the raw observation.  Images are the policy's own layout (channel-first after SB3's
``VecTransposeImage``), raw 0..255 values, divided by 255 inside as SB3 does.
"""

from __future__ import annotations

import json
import math
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.agents.importers.common import (ImporterError, check_env, cnn_stack, dense_chain, file_sha256,
                                            mlp_chain)
from cpjax.agents.importers.policy import ImportedPolicy, TorchStack, action_space_of, obs_norm_params
from cpjax.agents.importers.torchfile import SB3_VECNORMALIZE, read_pickle, read_torch_bytes
from cpjax.types import Env, Params

__all__ = ["load_sb3", "read_vecnormalize"]

_TORCH_ACTIVATIONS = {"Tanh": "tanh", "ReLU": "relu", "ELU": "elu", "SiLU": "silu", "GELU": "gelu", "Sigmoid": "sigmoid"}


def _policy_activation(name: str, kwargs: Any, default: str) -> str:
    """``policy_kwargs["activation_fn"]``, from the readable name SB3 writes beside the pickled dict
    (``"<class 'torch.nn.modules.activation.ReLU'>"``); the algorithm's default when absent."""
    text = kwargs.get("activation_fn") if isinstance(kwargs, dict) else None
    if text is None:
        return default
    m = re.fullmatch(r"<class 'torch\.nn\.modules\.activation\.(\w+)'>", str(text))
    if not m or m.group(1) not in _TORCH_ACTIVATIONS:
        raise ImporterError(f"{name}: policy_kwargs' activation_fn {text} is not one cpjax imports; "
                            f"allowed: {', '.join(_TORCH_ACTIVATIONS)}")
    return _TORCH_ACTIVATIONS[m.group(1)]


def _floats(text: Any, name: str, what: str) -> np.ndarray:
    if not isinstance(text, str) or "..." in text:
        raise ImporterError(f"{name}: the {what} bounds are not readable from the saved data")
    return np.array([float(v) for v in re.sub(r"[\[\]]", " ", text).split()], np.float64)


def _space(d: dict, name: str, what: str) -> dict:
    """The readable fields SB3 writes beside a pickled gymnasium space."""
    kind = str(d.get(":type:", ""))
    if "spaces.discrete.Discrete" in kind:
        if int(d.get("start", 0) or 0) != 0:
            raise ImporterError(f"{name}: a Discrete {what} space with start != 0 is not supported")
        return {"kind": "discrete", "n": int(d["n"])}
    if "spaces.box.Box" in kind:
        out = {"kind": "box", "shape": tuple(int(s) for s in d["_shape"]), "dtype": str(d.get("dtype"))}
        if what == "action":
            out["low"], out["high"] = _floats(d.get("low"), name, what), _floats(d.get("high"), name, what)
        return out
    raise ImporterError(f"{name}: {what} space {kind or '?'} is not supported; allowed: Box, Discrete")


def read_vecnormalize(path: str | Path) -> dict:
    """The observation statistics of a ``VecNormalize.save`` file, read through the allow-list.

    Returns:
      ``{"mean": [obs_dim], "var": [obs_dim], "epsilon", "clip_obs", "norm_obs"}``.
    """
    path = Path(path)
    if not path.is_file():
        raise ImporterError(f"{path} does not exist")
    vn = read_pickle(path.read_bytes(), str(path), SB3_VECNORMALIZE)
    rms = getattr(vn, "obs_rms", None)
    if not hasattr(rms, "mean"):
        raise ImporterError(f"{path}: no single obs_rms statistics (a Dict observation space is not supported)")
    return {"mean": np.asarray(rms.mean, np.float64), "var": np.asarray(rms.var, np.float64),
            "epsilon": float(getattr(vn, "epsilon", 1e-8)), "clip_obs": float(getattr(vn, "clip_obs", 10.0)),
            "norm_obs": bool(getattr(vn, "norm_obs", True))}


def _features(state: dict, prefixes: tuple[str, ...], name: str) -> tuple[list, str]:
    """A NatureCNN feature extractor under the first prefix that has one (``cnn`` + ``linear``)."""
    for p in prefixes:
        if f"{p}cnn.0.weight" in state:
            convs = cnn_stack(state, f"{p}cnn.", name)
            linear = dense_chain(state, f"{p}linear.", name, "relu", "relu")
            return convs, linear
    if any(".cnn." in k or k.startswith("cnn.") for k in state) or any("features_extractor." in k for k in state):
        raise ImporterError(f"{name}: a features extractor that is not SB3's NatureCNN or Flatten is not supported")
    return [], []


def _build(state: dict, data: dict, name: str) -> tuple[str, list, list, dict]:
    """(head, conv layers, dense layers, extra params) from SB3's state_dict."""
    kw = data.get("policy_kwargs", {})
    if data.get("use_sde"):
        raise ImporterError(f"{name}: gSDE policies (use_sde=True) are not supported")
    if "action_net.weight" in state:  # ActorCriticPolicy: PPO, A2C
        act = _policy_activation(name, kw, "tanh")
        convs, feats = _features(state, ("pi_features_extractor.", "features_extractor."), name)
        layers = feats + mlp_chain(state, "mlp_extractor.policy_net.", act) + dense_chain(state, "action_net.", name)
        extra = {}
        if "log_std" in state:
            if state["log_std"].ndim != 1:
                raise ImporterError(f"{name}: a state-dependent log_std (gSDE) is not supported")
            extra["log_std"] = state["log_std"]
            return "gaussian", convs, layers, extra
        return "logits", convs, layers, extra
    if "actor.mu.0.weight" in state or "actor.mu.weight" in state:  # TD3 / DDPG / SAC
        act = _policy_activation(name, kw, "relu")
        convs, feats = _features(state, ("actor.features_extractor.",), name)
        if "actor.latent_pi.0.weight" in state:  # SAC: latent_pi then mu, tanh applied by the distribution
            layers = feats + mlp_chain(state, "actor.latent_pi.", act) + dense_chain(state, "actor.mu.", name, last="tanh")
        else:  # TD3 / DDPG: mu = [Linear, act, ..., Linear, Tanh]
            layers = feats + dense_chain(state, "actor.mu.", name, act, "tanh")
        return "squashed", convs, layers, {}
    if "q_net.q_net.0.weight" in state or "q_net.q_net.weight" in state:  # DQN
        act = _policy_activation(name, kw, "relu")
        convs, feats = _features(state, ("q_net.features_extractor.",), name)
        return "logits", convs, feats + dense_chain(state, "q_net.q_net.", name, act), {}
    raise ImporterError(f"{name}: not an SB3 policy cpjax imports (keys {', '.join(list(state)[:4])}, ...); "
                       "supported: PPO, A2C, DQN, TD3, DDPG, SAC with MlpPolicy or CnnPolicy")


def load_sb3(path: str | Path, env: Env | None = None, vecnormalize: str | Path | None = None
             ) -> tuple[ImportedPolicy, Params, dict]:
    """An SB3 agent as ``(policy, params, manifest)``; ``policy`` satisfies ``cpjax.types.Policy``.

    Args:
      path: the ``.zip`` written by ``model.save``.
      env: the cpjax env it will act in (its observation size and action space are checked
        against the agent's); ``None`` takes the action space from the file.
      vecnormalize: a ``VecNormalize.save`` file whose observation statistics the agent was trained with.
    Raises:
      CheckpointError: a file that is not an SB3 agent, one that would run code when unpickled
        (``UnsafeFileError``), an unsupported policy, or one that does not fit ``env``.
    """
    path = Path(path)
    name = str(path)
    if not path.is_file():
        raise ImporterError(f"{path} does not exist")
    try:
        zf = zipfile.ZipFile(path)
        data = json.loads(zf.read("data"))
        blob = zf.read("policy.pth")
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError) as e:
        raise ImporterError(f"{name}: not a Stable-Baselines3 save (a zip with data and policy.pth): {e}") from None
    state = read_torch_bytes(blob, f"{name}:policy.pth")
    obs_sp = _space(data["observation_space"], name, "observation")
    act_sp = _space(data["action_space"], name, "action")
    if obs_sp["kind"] != "box":
        raise ImporterError(f"{name}: a Discrete observation space is not supported")
    head, convs, dense, extra = _build(state, data, name)
    if act_sp["kind"] == "box" and head == "logits" or act_sp["kind"] == "discrete" and head != "logits":
        raise ImporterError(f"{name}: a {head} policy for a {act_sp['kind']} action space is not supported")
    if act_sp["kind"] == "box":
        low, high = act_sp["low"], act_sp["high"]
        if len(act_sp["shape"]) != 1 or np.ptp(low) or np.ptp(high) or not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise ImporterError(f"{name}: the action box must be 1-D with one finite low and high (cpjax's BoxSpace); "
                               f"it has low {low.tolist()}, high {high.tolist()}")
        space = action_space_of(head, int(act_sp["shape"][0]), low[0], high[0])
    else:
        space = action_space_of(head, act_sp["n"], 0, 0)
    image = bool(convs)
    kw = data.get("policy_kwargs", {})
    normalize_images = not (isinstance(kw, dict) and kw.get("normalize_images") is False)
    params: dict[str, Any] = {"net": {**{f"conv_{i}": p for i, (p, _) in enumerate(convs)},
                                      **{f"dense_{i}": p for i, (p, _) in enumerate(dense)}}, **extra}
    norm = read_vecnormalize(vecnormalize) if vecnormalize else None
    if norm and norm["norm_obs"]:
        params["obs_norm"] = obs_norm_params(norm["mean"], norm["var"], norm["epsilon"])
    module = TorchStack(obs_sp["shape"], tuple(c for _, c in convs), tuple(d for _, d in dense))
    policy = ImportedPolicy(module, space, head, normalized="obs_norm" in params,
                            pixel_scale=1 / 255 if image and normalize_images and obs_sp["dtype"] == "uint8" else 1.0,
                            clip_obs=norm["clip_obs"] if norm else math.inf)
    check_env(policy, params, env, name)
    manifest = {"kind": "victim", "source": "sb3", "file": name, "sha256": file_sha256(path, vecnormalize),
                "head": head, "obs_shape": list(obs_sp["shape"]), "vecnormalize": str(vecnormalize) if vecnormalize else None,
                "sb3_version": zf.read("_stable_baselines3_version").decode().strip()
                if "_stable_baselines3_version" in zf.namelist() else None}
    if env is not None:
        manifest["env"] = env.name
    return policy, params, manifest
