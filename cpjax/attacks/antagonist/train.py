"""Training the antagonist with PPO (one budget, or one per budget in one vmapped program) and export.

:func:`train` runs ``cpjax.agents.ppo.train`` on an :class:`~cpjax.attacks.antagonist.env.AttackEnv`
with :func:`~cpjax.attacks.antagonist.env.antagonist_head`; :func:`train_budgets` vmaps PPO's update
over the budget N; :func:`export_antagonist` turns a trained actor into an
:class:`~cpjax.attacks.antagonist.scheduler.Antagonist` and its parameters.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp

from cpjax.attacks.antagonist.env import AttackEnv, AttackEnvParams
from cpjax.attacks.antagonist.scheduler import Antagonist, AntagonistParams
from cpjax.types import Array, PyTree


def train(config, attack_env: AttackEnv, env_params: AttackEnvParams, **kwargs):
    """Train the antagonist with ``cpjax.agents.ppo.train`` and :meth:`AttackEnv.head`.

    Args:
      config: a ``PPOConfig``.
      attack_env: the :class:`AttackEnv`.
      env_params: its ``AttackEnvParams`` (victim, budget, ...).
      **kwargs: forwarded to ``ppo.train`` (``checkpoint_path``, ``checkpoint_every``, ``resume``,
        ``progress``, ``on_call``, ``devices``: data-parallel PPO); ``init_log_std`` and ``init_attack_logit`` go to the head
        (:func:`antagonist_head`).
    Returns:
      ``(trainer, state, history)`` as ``ppo.train``.
    """
    from cpjax.agents.ppo.train import train as ppo_train

    head = attack_env.head(kwargs.pop("init_log_std", 0.0), kwargs.pop("init_attack_logit", 0.0))
    return ppo_train(config, attack_env, env_params, head=head, **kwargs)


def train_budgets(
    config,
    attack_env: AttackEnv,
    env_params: AttackEnvParams,
    budgets: tuple[int, ...] | list[int],
    *,
    init_log_std: float = 0.0,
    init_attack_logit: float = 0.0,
    progress: bool = True,
    checkpoint_path: str | Path | None = None,
    checkpoint_every: int = 0,
    resume: bool = False,
    on_call=None,
    devices: int | str = 1,
):
    """Train one antagonist per budget N in one program: PPO's update ``vmap``-ped over the budget.

    Every budget's run is the run :func:`train` makes with the same config and seed (same initial
    parameters, same keys; only ``env_params.budget`` differs), but all of them advance in one
    jitted call over ``len(budgets) * config.num_envs`` envs, which keeps an accelerator busy where
    one budget's envs alone would not.  The budget is the only batched input (``in_axes``): the
    victim and the inner env's params are shared, not copied.

    Args:
      config: a ``PPOConfig`` (per budget: ``num_envs`` envs each).
      attack_env: the :class:`AttackEnv`.
      env_params: its ``AttackEnvParams``; its ``budget`` is replaced by each of ``budgets``.
      budgets: the N to train, each >= 1.
      init_log_std, init_attack_logit, progress, checkpoint_path, checkpoint_every, resume, on_call: as
        :func:`train` (the two ``init_`` arguments go to :func:`antagonist_head`)
        (the checkpoint holds all budgets' states; it resumes only for the same budgets).
      devices: each budget's envs split over this many devices (``"all"`` or an int; ``ppo.make_train``).
    Returns:
      ``(trainer, state, history)``: ``state`` is a ``PPOState`` whose leaves have a leading
      ``[len(budgets)]`` axis (:func:`budget_slice` takes one out, for :func:`export_antagonist`);
      each ``history`` row holds the metrics per budget as ``<name>/n<N>``.
    """
    from cpjax.agents.common import load_train_state, save_train_state, train_resumable
    from cpjax.agents.ppo.train import make_train

    budgets = tuple(int(n) for n in budgets)
    if not budgets or min(budgets) < 1 or len(set(budgets)) != len(budgets):
        raise ValueError(f"budgets must be distinct ints >= 1, got {budgets}")
    trainer = make_train(config, attack_env, env_params, attack_env.head(init_log_std, init_attack_logit), devices)
    fns = trainer.fns
    batched = env_params.replace(budget=jnp.asarray(budgets, jnp.int32))
    axes = jax.tree_util.tree_map(lambda _: None, env_params).replace(budget=0)
    init = jax.jit(jax.vmap(fns.init, in_axes=(None, axes)))  # one seed: every budget starts alike

    @jax.jit
    def update(state):
        state, metrics = jax.vmap(fns.update, in_axes=(0, axes))(state, batched)
        rows = {f"{k}/n{n}": v[i] for k, v in metrics.items() for i, n in enumerate(budgets)}
        return state, {**rows, "last_return": jnp.nanmean(metrics["last_return"], axis=0)}  # the bar's figure

    algo = "ppo-antagonist-budgets-" + "-".join(map(str, budgets))

    def save(state):
        it = int(state.iteration[0])
        save_train_state(checkpoint_path, state, algo=algo, env_name=attack_env.name, config=config,
                         extra={"budgets": list(budgets), "iteration": it, "env_steps": it * config.steps_per_iter})

    def load():
        return load_train_state(checkpoint_path, lambda: init(jax.random.key(config.seed), batched), algo=algo,
                                env_name=attack_env.name, config=config)[0]

    state, history = train_resumable(
        update, lambda: init(jax.random.key(config.seed), batched), load, save,
        checkpoint_path=checkpoint_path, checkpoint_every=checkpoint_every, resume=resume, on_call=on_call,
        iteration=lambda s: int(s.iteration[0]), num_iters=config.num_iters, iters_per_call=config.iters_per_call,
        steps_per_iter=config.steps_per_iter, progress=progress,
        desc=f"antagonists {attack_env.env.name} N={','.join(map(str, budgets))}",
    )
    return trainer, state, history


def budget_slice(state: PyTree, i: int) -> PyTree:
    """Budget ``i``'s state (by position in ``budgets``) out of :func:`train_budgets`' batched state."""
    return jax.tree_util.tree_map(lambda x: x[i], state)


def export_antagonist(trainer, state, budget: int | Array | None = None) -> tuple[Antagonist, AntagonistParams]:
    """The trained PPO actor as an :class:`Antagonist` and its parameters.

    Args:
      trainer: the ``PPOTrainer`` of an :class:`AttackEnv`.
      state: its ``PPOState``.
      budget: N for the budget features (default: the trainer's ``env_params.budget``).
    """
    aenv = trainer.env
    if not isinstance(aenv, AttackEnv):
        raise TypeError(f"export_antagonist needs a trainer of an AttackEnv, got env {aenv!r}")
    cfg = trainer.config
    ant = Antagonist(trainer.networks.actor, aenv.victim_space, aenv.env.obs_dim, aenv.budget_obs)
    budget = trainer.env_params.budget if budget is None else budget
    stats = state.obs_stats
    d = aenv.obs_dim
    params = AntagonistParams(
        actor=jax.tree_util.tree_map(jnp.asarray, state.params["actor"]),
        obs_mean=jnp.asarray(stats.mean) if cfg.normalize_obs else jnp.zeros((d,)),
        obs_std=jnp.asarray(stats.std) if cfg.normalize_obs else jnp.ones((d,)),
        budget=jnp.asarray(budget, jnp.int32),
    )
    return ant, params
