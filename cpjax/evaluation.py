"""Natural (unattacked) performance of a victim, through the same episode code the attacks use."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.attacks.episode import AttackParams, EpisodeConfig, NoAttack, make_episode_fn
from cpjax.types import Env, Params, Policy, PyTree


def natural_return(env: Env, env_params: PyTree, policy: Policy, params: Params, seeds: int = 20, max_steps: int | None = None) -> dict:
    """Mean ± std return, steps and crash count of the unattacked victim over seeds 0..seeds-1."""
    max_steps = max_steps or int(getattr(env_params, "max_steps", 1000))
    run = jax.jit(make_episode_fn(EpisodeConfig(max_steps=max_steps, force=True), env, policy, NoAttack(policy), None))
    keys = jax.vmap(jax.random.key)(jnp.arange(seeds))
    p = AttackParams(scheduler=jnp.zeros((seeds,)), perturb=jnp.zeros((seeds,)), budget=jnp.zeros((seeds,), jnp.int32))
    m = jax.device_get(run(keys, env_params, params, p)[0])
    return {
        "return_mean": float(np.mean(m.ret)), "return_std": float(np.std(m.ret)),
        "steps_mean": float(np.mean(m.steps)), "crashed": int(np.sum(m.crashed)), "episodes": seeds,
        "max_steps": max_steps,
    }
