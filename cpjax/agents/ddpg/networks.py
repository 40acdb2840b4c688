"""DDPG/TD3 networks: a deterministic actor (pre-tanh output) and an ensemble of Q critics.

The actor is a plain ``MLP`` whose output ``y [act_dim]`` is *pre-tanh*: the action is
``mid + half * tanh(y)``, exactly ``cpjax.agents.networks.NetworkPolicy.output``, so the exported
victim is ``NetworkPolicy(actor, action_space)`` with the actor's own parameters.  Internally the
learner works in the normalised action ``tanh(y) in [-1, 1]^act_dim``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from cpjax.agents.networks import MLP
from cpjax.types import Array, Params, PRNGKey

__all__ = ["QNetwork", "DDPGNetworks", "make_ddpg_networks"]


class QNetwork(nn.Module):
    """Q(obs, a): obs ``[..., obs_dim]``, a ``[..., act_dim]`` normalised -> ``[...]``."""

    hidden: Sequence[int]
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: Array, action: Array) -> Array:
        x = jnp.concatenate([obs, action], axis=-1)
        return MLP(tuple(self.hidden), 1, activation=self.activation)(x)[..., 0]


class DDPGNetworks(NamedTuple):
    actor: MLP  # obs -> pre-tanh action
    critic: QNetwork
    num_critics: int  # 1 for DDPG, 2 for TD3

    def init_actor(self, key: PRNGKey, obs_dim: int) -> Params:
        return self.actor.init(key, jnp.zeros((obs_dim,)))

    def init_critics(self, key: PRNGKey, obs_dim: int, act_dim: int) -> Params:
        """``num_critics`` independent critics, parameters stacked on a leading axis."""
        keys = jax.random.split(key, self.num_critics)
        return jax.vmap(lambda k: self.critic.init(k, jnp.zeros((obs_dim,)), jnp.zeros((act_dim,))))(
            keys
        )

    def action(self, actor_params: Params, obs: Array) -> Array:
        """Normalised action ``tanh(actor(obs))`` in ``[-1, 1]``."""
        return jnp.tanh(self.actor.apply(actor_params, obs))

    def q_values(self, critic_params: Params, obs: Array, action: Array) -> Array:
        """All critics: ``[num_critics, ...]``."""
        return jax.vmap(self.critic.apply, in_axes=(0, None, None))(critic_params, obs, action)


def make_ddpg_networks(
    act_dim: int,
    actor_hidden: Sequence[int] = (256, 256),
    critic_hidden: Sequence[int] = (256, 256),
    activation: str = "relu",
    num_critics: int = 1,
) -> DDPGNetworks:
    return DDPGNetworks(
        actor=MLP(tuple(actor_hidden), act_dim, activation=activation, final_scale=0.01),
        critic=QNetwork(tuple(critic_hidden), activation),
        num_critics=num_critics,
    )
