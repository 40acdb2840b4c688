"""PPO networks: separate policy and value MLPs, with a swappable distribution head.

A *head* is a flax module mapping torso features ``[..., h]`` to a distribution from
``cpjax.agents.distributions``.  :func:`default_head` picks one from the action space; pass your
own (e.g. ``JointHead((BernoulliHead(), GaussianHead(act_dim)))`` for the antagonist's
``(attack?, target action)``) and PPO trains it unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from cpjax.agents.distributions import SQUASH_MODES, Bernoulli, Categorical, DiagGaussian, Joint
from cpjax.agents.networks import MLP
from cpjax.types import ActionSpace, Array, BoxSpace, DiscreteSpace

__all__ = [
    "CategoricalHead",
    "GaussianHead",
    "BernoulliHead",
    "JointHead",
    "default_head",
    "Actor",
    "Critic",
    "PPONetworks",
    "make_ppo_networks",
    "VictimActor",
    "victim_output",
]

_ACT = {"tanh": nn.tanh, "relu": nn.relu, "silu": nn.silu}


# ---------------------------------------------------------------------------------------- heads
class CategoricalHead(nn.Module):
    """``n`` logits from the features."""

    n: int

    @nn.compact
    def __call__(self, x: Array) -> Categorical:
        return Categorical(nn.Dense(self.n, kernel_init=nn.initializers.orthogonal(0.01))(x))


class GaussianHead(nn.Module):
    """Diagonal Gaussian: mean from the features, log-std a free parameter (state-independent).

    ``squash`` (``"tanh"`` by default, matching ``NetworkPolicy``) maps raw samples into
    ``[low, high]``; see ``DiagGaussian``.
    """

    act_dim: int
    squash: str = "tanh"
    low: float = -1.0
    high: float = 1.0
    init_log_std: float = 0.0

    @nn.compact
    def __call__(self, x: Array) -> DiagGaussian:
        if self.squash not in SQUASH_MODES:
            raise ValueError(f"GaussianHead squash must be one of {SQUASH_MODES}, got {self.squash!r}")
        mean = nn.Dense(self.act_dim, kernel_init=nn.initializers.orthogonal(0.01))(x)
        log_std = self.param(
            "log_std", nn.initializers.constant(self.init_log_std), (self.act_dim,)
        )
        return DiagGaussian(mean, log_std, squash=self.squash, low=self.low, high=self.high)


class BernoulliHead(nn.Module):
    """One logit from the features; it starts near ``init_logit`` (p = sigmoid(init_logit))."""

    init_logit: float = 0.0

    @nn.compact
    def __call__(self, x: Array) -> Bernoulli:
        dense = nn.Dense(1, kernel_init=nn.initializers.orthogonal(0.01),
                         bias_init=nn.initializers.constant(self.init_logit))
        return Bernoulli(dense(x)[..., 0])


class JointHead(nn.Module):
    """Independent heads on the same features; a ``Joint`` distribution over a tuple."""

    heads: Sequence[nn.Module]

    @nn.compact
    def __call__(self, x: Array) -> Joint:
        return Joint(tuple(h(x) for h in self.heads))


def default_head(action_space: ActionSpace, init_log_std: float = 0.0) -> nn.Module:
    """``CategoricalHead(n)`` for a discrete space, a tanh ``GaussianHead`` into the box otherwise
    (its log-std starting at ``init_log_std``)."""
    if isinstance(action_space, DiscreteSpace):
        return CategoricalHead(action_space.n)
    if isinstance(action_space, BoxSpace):
        return GaussianHead(
            action_space.act_dim, squash="tanh", low=action_space.low, high=action_space.high,
            init_log_std=init_log_std,
        )
    raise TypeError(f"no default head for action space {action_space!r}; pass head=...")


# -------------------------------------------------------------------------------------- networks
class Actor(nn.Module):
    """Policy: MLP torso then a distribution head.  obs ``[..., obs_dim]`` -> distribution."""

    hidden: Sequence[int]
    head: nn.Module
    activation: str = "tanh"

    @nn.compact
    def __call__(self, obs: Array):
        x = obs
        for h in self.hidden:
            x = _ACT[self.activation](
                nn.Dense(h, kernel_init=nn.initializers.orthogonal(jnp.sqrt(2.0)))(x)
            )
        return self.head(x)


class Critic(nn.Module):
    """State value: obs ``[..., obs_dim]`` -> ``[...]``."""

    hidden: Sequence[int]
    activation: str = "tanh"

    @nn.compact
    def __call__(self, obs: Array) -> Array:
        return MLP(tuple(self.hidden), 1, activation=self.activation)(obs)[..., 0]


class PPONetworks(NamedTuple):
    actor: Actor
    critic: Critic


def make_ppo_networks(
    action_space: ActionSpace,
    actor_hidden: Sequence[int] = (64, 64),
    critic_hidden: Sequence[int] = (64, 64),
    activation: str = "tanh",
    head: nn.Module | None = None,
    init_log_std: float = 0.0,
) -> PPONetworks:
    """Separate actor and critic MLPs; the head defaults to :func:`default_head` (``init_log_std``
    only matters there)."""
    head = default_head(action_space, init_log_std) if head is None else head
    return PPONetworks(
        actor=Actor(tuple(actor_hidden), head, activation),
        critic=Critic(tuple(critic_hidden), activation),
    )


# ---------------------------------------------------------------------------------------- export
def victim_output(dist) -> Array:
    """What ``NetworkPolicy`` expects from its module: logits, or the pre-tanh mean.

    Raises:
      TypeError: for a head ``NetworkPolicy`` cannot represent (a joint, a Bernoulli, or a
        Gaussian that is not tanh-squashed).
    """
    if isinstance(dist, Categorical):
        return dist.logits
    if isinstance(dist, DiagGaussian) and dist.squash == "tanh":
        return dist.mean
    raise TypeError(
        f"cannot export a {type(dist).__name__} head"
        + (f" with squash={dist.squash!r}" if isinstance(dist, DiagGaussian) else "")
        + " as a NetworkPolicy: it needs a Categorical head or a tanh-squashed GaussianHead"
    )


class VictimActor(nn.Module):
    """The exported deterministic actor: normalises raw obs inside, then ``victim_output``.

    Variables: ``{"params": {"actor": ...}, "obs_norm": {"mean": [obs_dim], "std": [obs_dim]}}``
    (``obs_norm`` only if ``normalize``).  Differentiable in the raw observation, which is what an
    observation-perturbation attack needs.
    """

    actor: Actor
    normalize: bool = False

    @nn.compact
    def __call__(self, obs: Array) -> Array:
        if self.normalize:
            d = obs.shape[-1]
            mean = self.variable("obs_norm", "mean", jnp.zeros, (d,)).value
            std = self.variable("obs_norm", "std", jnp.ones, (d,)).value
            obs = (obs - mean) / std
        return victim_output(self.actor(obs))


def victim_variables(actor_params: dict, obs_mean: Array | None, obs_std: Array | None) -> dict:
    """Assemble ``VictimActor`` variables from trained actor params and normaliser statistics."""
    out = {"params": {"actor": actor_params["params"]}}
    if obs_mean is not None:
        out["obs_norm"] = {"mean": jnp.asarray(obs_mean), "std": jnp.asarray(obs_std)}
    return jax.tree_util.tree_map(jnp.asarray, out)
