"""A2C: n-step returns, the actor-critic objective, and its RMSProp.

The defaults are OpenAI Baselines' ``a2c`` Atari settings, which follow Mnih et al. (2016), "Asynchronous
Methods for Deep Reinforcement Learning": 16 envs, 5-step returns (t_max = 5), RMSProp (decay 0.99,
eps 1e-5 under the square root, accumulators starting at 1 as TensorFlow's), lr 7e-4 annealed linearly
to 0, entropy 0.01, value 0.5, gradients clipped at global norm 0.5, gamma 0.99.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax

from cpjax.agents.common import RolloutSchedule
from cpjax.limits import check_ranges
from cpjax.types import Array

__all__ = ["A2CConfig", "nstep_returns", "a2c_objective", "make_rmsprop"]


@dataclasses.dataclass(frozen=True)
class A2CConfig(RolloutSchedule):
    """A2C hyper-parameters (one update of the whole ``num_envs × rollout_len`` batch per iteration)."""

    num_envs: int = 16  # B parallel envs
    rollout_len: int = 5  # T steps per env per iteration: the n of the n-step return
    lr: float = 7e-4
    anneal_lr: bool = True  # linear decay to 0 over total_steps
    gamma: float = 0.99
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    rms_decay: float = 0.99
    rms_eps: float = 1e-5
    total_steps: int = 10_000_000  # agent steps (all envs together)
    eval_steps: int = 27_000  # an episode's cap in agent steps
    seed: int = 0

    def __post_init__(self):
        for name in ("num_envs", "rollout_len", "total_steps", "eval_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"A2CConfig.{name} must be >= 1, got {getattr(self, name)}")
        check_ranges(self, positive=("lr", "max_grad_norm", "rms_eps"), nonnegative=("ent_coef", "vf_coef"),
                     unit=("gamma",))
        if not 0.0 < self.rms_decay < 1.0:
            raise ValueError(f"A2CConfig.rms_decay must be in (0, 1), got {self.rms_decay}")


def nstep_returns(reward: Array, done: Array, last_value: Array, gamma: float) -> Array:
    """Discounted n-step returns of a segment, bootstrapped from the value after its last step.

    ``R_t = r_t + gamma (1 - done_t) R_{t+1}``, ``R_T = last_value``: an episode's end (``done``)
    cuts the sum.

    Args:
      reward, done: ``[T, B]``.
      last_value: ``[B]``, the value of the observation after step ``T - 1``.
    Returns:
      ``[T, B]``.
    """
    not_done = 1.0 - done.astype(reward.dtype)

    def back(acc, x):
        r, nd = x
        acc = r + gamma * nd * acc
        return acc, acc

    _, ret = jax.lax.scan(back, last_value, (reward, not_done), reverse=True)
    return ret


def a2c_objective(log_prob: Array, value: Array, entropy: Array, returns: Array, vf_coef: float,
                  ent_coef: float) -> tuple[Array, dict]:
    """The actor-critic loss of a batch: ``-mean(log_prob · A) + vf_coef · ½ mean((R - V)²) - ent_coef · mean(H)``,
    with the advantage ``A = R - V`` held constant in the policy term.

    Args:
      log_prob, value, entropy, returns: ``[N]``.
    Returns:
      ``(loss, metrics)``.
    """
    adv = jax.lax.stop_gradient(returns - value)
    pg_loss = -jnp.mean(log_prob * adv)
    v_loss = 0.5 * jnp.mean((returns - value) ** 2)
    ent = jnp.mean(entropy)
    loss = pg_loss + vf_coef * v_loss - ent_coef * ent
    return loss, {"loss": loss, "pg_loss": pg_loss, "v_loss": v_loss, "entropy": ent}


def make_rmsprop(cfg: A2CConfig) -> optax.GradientTransformation:
    """Global-norm clipping, then RMSProp as TensorFlow's (eps inside the root, accumulators from 1)."""
    lr = optax.linear_schedule(cfg.lr, 0.0, cfg.num_iters) if cfg.anneal_lr else cfg.lr
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                       optax.rmsprop(lr, decay=cfg.rms_decay, eps=cfg.rms_eps, initial_scale=1.0, eps_in_sqrt=True))
