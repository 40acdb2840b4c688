"""Attacked episodes of trained antagonists through the episode driver (``make_episode_fn``).

Force mode imposes ``a'``; with a ``Perturbation`` (C&W) it runs in the loop.  The antagonist reads
its attack count from the driver (``wants_attack_count``), so the victim's env is used as it is.
For the evaluation protocol (test seeds, the matched random-timing control, the tests) see
``cpjax.studies.antagonist``.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from cpjax.attacks.antagonist.scheduler import Antagonist, AntagonistParams
from cpjax.attacks.episode import AttackParams, EpisodeConfig, EpisodeMetrics, make_episode_fn
from cpjax.types import Array, Env, Params, Perturbation, Policy, PyTree


def stack_params(params: list[AntagonistParams]) -> AntagonistParams:
    """Several antagonists' parameters (same structure) stacked on a leading axis, for :func:`evaluate_budgets`."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *params)


@functools.lru_cache(maxsize=16)
def _runner(cfg: EpisodeConfig, env: Env, policy: Policy, antagonist: Antagonist, perturbation, over_budgets: bool):
    run = make_episode_fn(cfg, env, policy, antagonist, perturbation)
    return jax.jit(jax.vmap(run, in_axes=(None, None, None, 0)) if over_budgets else run)


def _seed_keys(seeds: int) -> Array:
    return jax.vmap(jax.random.key)(jnp.arange(seeds))


def _attack_params(params: AntagonistParams, seeds: int, perturbation: Perturbation | None,
                   perturb_hyper: PyTree) -> AttackParams:
    """``AttackParams`` for ``seeds`` episodes of one antagonist, run with its own ``params.budget``."""
    bcast = lambda tree: jax.tree_util.tree_map(  # noqa: E731
        lambda x: jnp.broadcast_to(jnp.asarray(x), (seeds,) + jnp.shape(x)), tree)
    hyper = jnp.zeros((seeds,)) if perturbation is None else bcast(perturb_hyper)
    return AttackParams(scheduler=bcast(params), perturb=hyper, budget=jnp.full((seeds,), params.budget, jnp.int32))


def evaluate(
    antagonist: Antagonist,
    params: AntagonistParams,
    env: Env,
    env_params: PyTree,
    policy: Policy,
    victim_params: Params,
    *,
    seeds: int = 20,
    max_steps: int | None = None,
    budget: int | None = None,
    perturbation: Perturbation | None = None,
    perturb_hyper: PyTree = None,
    record: bool = False,
) -> tuple[EpisodeMetrics, Any]:
    """Attacked episodes of seeds ``0..seeds-1``; ``budget=0`` gives the unattacked reference through
    the same compiled function.

    Returns:
      ``(EpisodeMetrics with [seeds] numpy leaves, trace or None)``.
    """
    max_steps = max_steps or int(getattr(env_params, "max_steps", 1000))
    budget = int(params.budget) if budget is None else int(budget)
    params = params.replace(budget=jnp.asarray(budget, jnp.int32))
    cfg = EpisodeConfig(max_steps=max_steps, force=perturbation is None, record=record)
    run = _runner(cfg, env, policy, antagonist, perturbation, False)
    m, trace = run(_seed_keys(seeds), env_params, victim_params, _attack_params(params, seeds, perturbation, perturb_hyper))
    return jax.device_get(m), (jax.device_get(trace) if record else None)


def evaluate_budgets(
    antagonist: Antagonist,
    params: AntagonistParams,
    env: Env,
    env_params: PyTree,
    policy: Policy,
    victim_params: Params,
    *,
    seeds: int = 20,
    max_steps: int | None = None,
    perturbation: Perturbation | None = None,
    perturb_hyper: PyTree = None,
) -> EpisodeMetrics:
    """:func:`evaluate` for K antagonists at once (one per budget), in one jitted call.

    Args:
      params: ``AntagonistParams`` with a leading ``[K]`` axis (``params.budget`` ``[K]``: each
        antagonist runs with its own budget), e.g. :func:`stack_params` of exported antagonists.
      the rest: as :func:`evaluate` (the same seeds for every antagonist).
    Returns:
      ``EpisodeMetrics`` with ``[K, seeds]`` numpy leaves; row k equals ``evaluate`` of antagonist k
      (under the vmap the driver's ``lax.cond`` around the perturbation becomes a select, so C&W
      runs on every step of every episode).
    """
    max_steps = max_steps or int(getattr(env_params, "max_steps", 1000))
    cfg = EpisodeConfig(max_steps=max_steps, force=perturbation is None, record=False)
    run = _runner(cfg, env, policy, antagonist, perturbation, True)
    attack_params = jax.vmap(lambda p: _attack_params(p, seeds, perturbation, perturb_hyper))(params)
    m, _ = run(_seed_keys(seeds), env_params, victim_params, attack_params)
    return jax.device_get(m)
