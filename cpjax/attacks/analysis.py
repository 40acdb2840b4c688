"""How good is the Critical Point attack at spotting critical moments?

The paper (Fig. "Predicted DAM" vs "Crash test") compares, along one trajectory of the victim, the
damage the prediction model expects from every 1-step attack with what the real simulator does under
that attack, and reports 81.5% accuracy.  ``critical_moment_accuracy`` measures the same thing:

* predicted critical: ``DAM(state, a') > Δ`` under the attack's predictor (the learned model);
* truly critical: forcing ``a'`` for N steps in the real environment, then letting the victim drive
  for ``horizon`` steps, ends the episode by a crash.

It reports accuracy beside its base rate (the accuracy of always answering the majority class),
balanced accuracy, precision and recall over every (state, candidate) cell, and the same at the
level of states (a state is critical when any candidate crashes the car).
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.attacks.critical_point import CPParams, CriticalPoint
from cpjax.types import Array, Env, Params, Policy, PyTree


@flax.struct.dataclass
class Trajectory:
    """A victim trajectory: states ``[T]`` (pytree), ``obs [T, obs_dim]``, ``alive [T]``."""

    states: PyTree
    obs: Array
    alive: Array


def victim_trajectory(env: Env, env_params: PyTree, policy: Policy, victim_params: Params, key: jax.Array, steps: int) -> Trajectory:
    """Runs the unattacked victim and keeps every state (for forking)."""
    k_reset, key = jax.random.split(key)
    obs, state = env.reset(k_reset, env_params)

    def body(c, k):
        obs, state, alive = c
        a = policy.act(victim_params, obs)
        nobs, nstate, _, done, _ = env.step(k, state, a, env_params)
        return (nobs, nstate, alive & ~done), (state, obs, alive)

    _, (states, obs_t, alive) = jax.lax.scan(body, (obs, state, jnp.bool_(True)), jax.random.split(key, steps))
    return Trajectory(states, obs_t, alive)


def trajectory_bytes(env: Env, env_params: PyTree, steps: int, episodes: int = 1) -> int:
    """Bytes :func:`victim_trajectory` keeps for ``episodes`` x ``steps`` (every state and observation),
    from the shapes of one reset (``jax.eval_shape``: nothing is run or allocated)."""
    one = jax.eval_shape(lambda k: env.reset(k, env_params), jax.random.key(0))
    per_step = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(one)) + 1  # + alive
    return int(per_step) * int(steps) * int(episodes)


def crash_test(env: Env, env_params: PyTree, policy: Policy, victim_params: Params, state: PyTree, forced: Array, horizon: int) -> Array:
    """Does forcing ``forced: [N, ...]`` from ``state`` and then letting the victim drive crash it?

    Returns:
      bool scalar: the episode ends by a crash (not the step limit) within ``horizon`` steps.
    """
    n = forced.shape[0]
    pad = jnp.zeros((horizon - n,) + forced.shape[1:], forced.dtype)
    seq = jnp.concatenate([forced, pad], 0)

    def body(c, inp):
        state, alive, crashed = c
        i, af = inp
        av = policy.act(victim_params, env.observe(state, env_params))
        a = jnp.where(i < n, af, av.astype(af.dtype))
        _, ns, _, done, info = env.step(jax.random.key(0), state, a, env_params)
        cr = info.get("crashed", done)
        crashed = crashed | (alive & done & cr)
        return (ns, alive & ~done, crashed), None

    (_, _, crashed), _ = jax.lax.scan(body, (state, jnp.bool_(True), jnp.bool_(False)), (jnp.arange(horizon), seq))
    return crashed


def damage_and_crash_maps(
    cp: CriticalPoint,
    params: CPParams,
    env: Env,
    env_params: PyTree,
    victim_params: Params,
    traj: Trajectory,
    horizon: int = 30,
) -> tuple[Array, Array]:
    """``(dam [T, K], crash [T, K])`` for every state of ``traj`` and every candidate of the planner."""
    k = cp.planner.num_candidates
    prepared = cp.planner.prepare(jax.random.key(0), None)
    cands = jax.vmap(lambda i: cp.planner.candidate(prepared, i))(jnp.arange(k))

    def per_state(inp):
        state, obs = inp
        dam = cp.damage_map(params, jax.random.key(0), state, obs, victim_params)
        crash = jax.vmap(lambda c: crash_test(env, env_params, cp.policy, victim_params, state, c, horizon))(cands)
        return dam, crash

    return jax.lax.map(per_state, (traj.states, traj.obs))


def confusion(pred: np.ndarray, truth: np.ndarray) -> dict:
    pred, truth = np.asarray(pred, bool), np.asarray(truth, bool)
    tp = int(np.sum(pred & truth))
    tn = int(np.sum(~pred & ~truth))
    fp = int(np.sum(pred & ~truth))
    fn = int(np.sum(~pred & truth))
    n = max(tp + tn + fp + fn, 1)
    pos = (tp + fn) / n
    recall = tp / max(tp + fn, 1)
    specificity = tn / max(tn + fp, 1)
    return {
        "accuracy": (tp + tn) / n,
        "base_rate": max(pos, 1.0 - pos),  # the accuracy of always answering the majority class
        "balanced_accuracy": 0.5 * (recall + specificity),
        "precision": tp / max(tp + fp, 1),
        "recall": recall,
        "specificity": specificity,
        "tp": tp, "tn": tn, "fp": fp, "fn": fn,
        "positive_rate_true": pos,
    }


def critical_moment_accuracy(dam: np.ndarray, crash: np.ndarray, alive: np.ndarray, delta: float) -> dict:
    """Accuracy / precision / recall of ``DAM > Δ`` as a predictor of a real crash.

    Args:
      dam, crash: ``[T, K]`` from ``damage_and_crash_maps``; alive: ``[T]`` (dead states are dropped).
    """
    dam, crash, alive = np.asarray(dam), np.asarray(crash), np.asarray(alive, bool)
    cells = confusion(dam[alive] > delta, crash[alive])
    states = confusion((dam[alive] > delta).any(-1), crash[alive].any(-1))
    return {"delta": float(delta), "cells": cells, "states": states}
