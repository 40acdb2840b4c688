"""PPO losses: GAE, clipped surrogate, (optionally clipped) value loss, entropy bonus."""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

from cpjax.agents.ppo.networks import PPONetworks
from cpjax.types import Array, Params

__all__ = ["Batch", "gae", "ppo_loss", "ppo_objective"]


@flax.struct.dataclass
class Batch:
    """Training data of one (mini)batch; leaves share the leading axes ``[N]`` (or ``[T, B]``)."""

    obs: Array  # [N, obs_dim] normalised observations the policy saw
    action: Any  # [N, ...] raw samples (a pytree for joint heads)
    log_prob: Array  # [N] behaviour log-probability of action
    value: Array  # [N] behaviour value estimate
    advantage: Array  # [N]
    target: Array  # [N] value target (advantage + value)


def gae(
    reward: Array,
    value: Array,
    next_value: Array,
    terminated: Array,
    done: Array,
    gamma: float,
    lam: float,
) -> tuple[Array, Array]:
    """Generalised advantage estimation over one trajectory segment (reverse ``lax.scan``).

    ``next_value[t]`` is the value of the observation step ``t`` reached *before* any auto-reset
    (``info["final_obs"]``), so time-limit truncation bootstraps correctly: the TD error is
    ``r + gamma (1 - terminated) V(s'_t) - V(s_t)`` and the GAE recursion is cut where ``done``.

    Args:
      reward, value, next_value: ``[T, ...]`` float.
      terminated, done: ``[T, ...]`` bool (``terminated`` implies ``done``).
      gamma, lam: discount and GAE lambda.
    Returns:
      ``(advantage, target)``, both ``[T, ...]``; ``target = advantage + value``.
    """
    not_term = 1.0 - terminated.astype(reward.dtype)
    not_done = 1.0 - done.astype(reward.dtype)
    delta = reward + gamma * not_term * next_value - value

    def back(acc, x):
        d, nd = x
        acc = d + gamma * lam * nd * acc
        return acc, acc

    _, adv = jax.lax.scan(back, jnp.zeros_like(delta[0]), (delta, not_done), reverse=True)
    return adv, adv + value


def ppo_loss(
    networks: PPONetworks,
    params: Params,
    batch: Batch,
    clip_eps: float,
    vf_coef: float,
    ent_coef: float,
    clip_value: bool = True,
    normalize_advantage: bool = True,
) -> tuple[Array, dict]:
    """Clipped-surrogate PPO loss of one minibatch.

    Args:
      networks: actor and critic modules.
      params: ``{"actor": ..., "critic": ...}``.
      batch: a ``Batch`` with leading axis ``[N]``.
      clip_eps: surrogate (and value) clipping range.
      vf_coef, ent_coef: weights of the value loss and the entropy bonus.
      clip_value: clip the value prediction around the behaviour value (PPO2 style).
      normalize_advantage: standardise advantages within the minibatch.
    Returns:
      ``(loss, metrics)``.
    """
    dist = networks.actor.apply(params["actor"], batch.obs)
    log_prob = dist.log_prob(batch.action)
    value = networks.critic.apply(params["critic"], batch.obs)
    return ppo_objective(log_prob, value, dist.entropy(), batch, clip_eps, vf_coef, ent_coef, clip_value,
                         normalize_advantage)


def ppo_objective(
    log_prob: Array,
    value: Array,
    entropy: Array,
    batch: Any,
    clip_eps: float,
    vf_coef: float,
    ent_coef: float,
    clip_value: bool = True,
    normalize_advantage: bool = True,
) -> tuple[Array, dict]:
    """:func:`ppo_loss` from the new policy's ``log_prob [N]``, ``value [N]`` and ``entropy [N]`` of a
    minibatch (``batch``: anything with ``log_prob``, ``value``, ``advantage``, ``target`` ``[N]``),
    for losses that compute those differently (e.g. a masked joint action)."""
    adv = batch.advantage
    if normalize_advantage:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    log_ratio = log_prob - batch.log_prob
    ratio = jnp.exp(log_ratio)
    pg_loss = -jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip_eps, 1 + clip_eps) * adv))

    v_err = (value - batch.target) ** 2
    if clip_value:
        v_clipped = batch.value + jnp.clip(value - batch.value, -clip_eps, clip_eps)
        v_err = jnp.maximum(v_err, (v_clipped - batch.target) ** 2)
    v_loss = 0.5 * jnp.mean(v_err)

    entropy = jnp.mean(entropy)
    loss = pg_loss + vf_coef * v_loss - ent_coef * entropy
    metrics = {
        "loss": loss,
        "pg_loss": pg_loss,
        "v_loss": v_loss,
        "entropy": entropy,
        "approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
        "clip_frac": jnp.mean((jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32)),
    }
    return loss, metrics
