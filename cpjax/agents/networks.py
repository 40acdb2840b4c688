"""Small flax networks shared by victims, antagonists and dynamics models."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from cpjax.types import ActionSpace, Array, BoxSpace, DiscreteSpace, Params


class MLP(nn.Module):
    """A plain MLP: ``hidden`` tanh/relu layers then a linear head of ``out`` units."""

    hidden: Sequence[int]
    out: int
    activation: str = "tanh"
    final_scale: float = 1.0

    @nn.compact
    def __call__(self, x: Array) -> Array:
        act = {"tanh": nn.tanh, "relu": nn.relu, "silu": nn.silu}[self.activation]
        for h in self.hidden:
            x = act(nn.Dense(h, kernel_init=nn.initializers.orthogonal(jnp.sqrt(2.0)))(x))
        return nn.Dense(self.out, kernel_init=nn.initializers.orthogonal(self.final_scale))(x)


@dataclasses.dataclass(frozen=True)
class NetworkPolicy:
    """A deterministic victim policy made of a flax module; satisfies ``cpjax.types.Policy``.

    For a ``BoxSpace`` the module output is squashed with ``tanh`` into the box; for a
    ``DiscreteSpace`` the module output is the logits.  ``output`` is what a perturbation attacks.
    A frozen dataclass (equal module and space: equal and same hash), so it can be a static
    argument of ``jax.jit``; its parameters are passed separately.
    """

    module: nn.Module
    action_space: ActionSpace

    def init(self, key: jax.Array, obs_dim: int) -> Params:
        return self.module.init(key, jnp.zeros((obs_dim,)))

    def output(self, params: Params, obs: Array) -> Array:
        y = self.module.apply(params, obs)
        if isinstance(self.action_space, BoxSpace):
            sp = self.action_space
            mid, half = 0.5 * (sp.high + sp.low), 0.5 * (sp.high - sp.low)
            # the module may output [mean, log_std] (PPO) or just the mean (DDPG): keep the mean.
            return mid + half * jnp.tanh(y[..., : sp.act_dim])
        return y

    def act(self, params: Params, obs: Array) -> Array:
        y = self.output(params, obs)
        if isinstance(self.action_space, DiscreteSpace):
            return jnp.argmax(y, axis=-1).astype(jnp.int32)
        return y
