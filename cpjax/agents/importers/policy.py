"""The flax network and ``cpjax.types.Policy`` an imported agent becomes.

Every supported network (SB3's MLP and NatureCNN policies, CleanRL's agents) is a stack of
convolutions (each followed by ReLU) and dense layers (each with its own activation), written here
once as :class:`TorchStack` with the original layer order and flattening, so the imported
parameters are the original tensors (transposed into flax's layout, nothing refitted).
"""

from __future__ import annotations

import dataclasses
import math

import flax.linen as nn
import jax.numpy as jnp
import numpy as np

from cpjax.checkpoint import CheckpointError
from cpjax.types import ActionSpace, Array, BoxSpace, DiscreteSpace, Params

__all__ = ["TorchStack", "ImportedPolicy", "ACTIVATIONS", "dense_params", "conv_params", "obs_norm_params"]

ACTIVATIONS = {"none": lambda x: x, "tanh": jnp.tanh, "relu": nn.relu, "elu": nn.elu, "silu": nn.silu,
               "gelu": lambda x: nn.gelu(x, approximate=False), "sigmoid": nn.sigmoid}
HEADS = ("gaussian", "squashed", "logits")


class TorchStack(nn.Module):
    """``convs`` then ``dense``, as torch runs them.

    Attributes:
      in_shape: the observation's shape in the original library, ``(C, H, W)`` for an image.
      convs: ``(features, kernel, stride)`` per convolution (VALID padding, ReLU after each).
      dense: ``(features, activation)`` per dense layer; the activation follows the layer.
    Input: ``[prod(in_shape)]`` (one observation, flat); output ``[dense[-1][0]]``.
    """

    in_shape: tuple[int, ...]
    convs: tuple[tuple[int, int, int], ...] = ()
    dense: tuple[tuple[int, str], ...] = ()

    @nn.compact
    def __call__(self, x: Array) -> Array:
        if self.convs:
            h = jnp.transpose(x.reshape(self.in_shape), (1, 2, 0))  # CHW -> HWC for flax
            for i, (f, k, s) in enumerate(self.convs):
                h = nn.relu(nn.Conv(f, (k, k), (s, s), padding="VALID", name=f"conv_{i}")(h))
            x = jnp.transpose(h, (2, 0, 1)).reshape(-1)  # torch's nn.Flatten order (C, H, W)
        for i, (f, act) in enumerate(self.dense):
            x = ACTIVATIONS[act](nn.Dense(f, name=f"dense_{i}")(x))
        return x


def dense_params(w: np.ndarray, b: np.ndarray) -> dict:
    """torch ``Linear`` (weight ``[out, in]``) as flax ``Dense`` (kernel ``[in, out]``)."""
    return {"kernel": np.ascontiguousarray(w.T, np.float32), "bias": np.asarray(b, np.float32)}


def conv_params(w: np.ndarray, b: np.ndarray) -> dict:
    """torch ``Conv2d`` (weight ``[out, in, kh, kw]``) as flax ``Conv`` (kernel ``[kh, kw, in, out]``)."""
    return {"kernel": np.ascontiguousarray(w.transpose(2, 3, 1, 0), np.float32), "bias": np.asarray(b, np.float32)}


@dataclasses.dataclass(frozen=True)
class ImportedPolicy:
    """An imported agent as a deterministic cpjax victim; satisfies ``cpjax.types.Policy``.

    The observation is the original library's, flattened (``[prod(obs_shape)]``; images as raw
    0..255 values in its channel-first layout).  Inside, as the library does: observation
    normalisation (``(obs - mean) / std`` clipped to ``±clip_obs``, from ``params["obs_norm"]``, the
    convention of cpjax's own victims, so an ε budget is in units of this std), image scaling by
    ``pixel_scale``, the network, then the head:

    * ``gaussian``: the network gives the mean, ``params["log_std"]`` the state-independent log-std;
      the deterministic action is the mean clipped into the box (SB3's ``predict``);
    * ``squashed``: the network ends in tanh; the action is that ``[-1, 1]`` value mapped onto the
      box (SB3 TD3/DDPG/SAC, CleanRL TD3/DDPG);
    * ``logits``: logits (or DQN's Q-values); the action is their argmax.

    ``output`` (what a perturbation attacks) is the action for a box, the logits for discrete.
    """

    module: TorchStack
    action_space: ActionSpace
    head: str
    normalized: bool = False
    pixel_scale: float = 1.0
    clip_obs: float = math.inf

    def __post_init__(self):
        if self.head not in HEADS:
            raise ValueError(f"head {self.head!r}; allowed: {', '.join(HEADS)}")
        if (self.head == "logits") != isinstance(self.action_space, DiscreteSpace):
            raise CheckpointError(f"a {self.head} policy cannot act in {self.action_space!r}")

    @property
    def obs_shape(self) -> tuple[int, ...]:
        return self.module.in_shape

    def features(self, params: Params, obs: Array) -> Array:
        """The network's input: normalised, scaled observation ``[obs_dim]``."""
        x = jnp.reshape(obs, (-1,)).astype(jnp.float32)
        if self.normalized:
            norm = params["obs_norm"]
            x = jnp.clip((x - norm["mean"]) / norm["std"], -self.clip_obs, self.clip_obs)
        return x * self.pixel_scale

    def raw(self, params: Params, obs: Array) -> Array:
        """The network's output: the mean (gaussian), the tanh value (squashed) or the logits."""
        return self.module.apply({"params": params["net"]}, self.features(params, obs))

    def output(self, params: Params, obs: Array) -> Array:
        y = self.raw(params, obs)
        sp = self.action_space
        if self.head == "gaussian":
            return jnp.clip(y, sp.low, sp.high)
        if self.head == "squashed":
            return sp.low + 0.5 * (y + 1.0) * (sp.high - sp.low)
        return y

    def act(self, params: Params, obs: Array) -> Array:
        y = self.output(params, obs)
        return jnp.argmax(y, axis=-1).astype(jnp.int32) if self.head == "logits" else y


def obs_norm_params(mean: np.ndarray, var: np.ndarray, eps: float) -> dict:
    """``params["obs_norm"]`` of running statistics: ``{"mean", "std"}`` with ``std = sqrt(var + eps)``."""
    mean, var = np.asarray(mean, np.float64), np.asarray(var, np.float64)
    return {"mean": mean.astype(np.float32), "std": np.sqrt(var + eps).astype(np.float32)}


def action_space_of(head: str, out: int, low: float, high: float) -> ActionSpace:
    return DiscreteSpace(out) if head == "logits" else BoxSpace(out, float(low), float(high))
