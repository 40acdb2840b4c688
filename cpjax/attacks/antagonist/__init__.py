"""The Antagonist attack (Sun et al., AAAI 2020, "Antagonist Attack" and Algorithm 2).

An adversarial agent, the *antagonist*, learns the attack strategy from the victim's end goal alone:
at every step it observes the state and outputs ``(p, a')``; if ``p > 0.5`` and fewer than ``N``
steps of the episode have been attacked, the victim is made to take ``a'`` (C&W perturbs its
observation so that its policy outputs ``a'``).  Its reward is ``-r``; it is trained with PPO.

One module per job:

* :mod:`~cpjax.attacks.antagonist.env`: :class:`AttackEnv`, the antagonist's environment (any
  ``Env`` plus the victim, force or perturb mode), and :func:`antagonist_head` for PPO;
* :mod:`~cpjax.attacks.antagonist.train`: :func:`train`, :func:`train_budgets` (PPO vmapped over N),
  :func:`export_antagonist`;
* :mod:`~cpjax.attacks.antagonist.scheduler`: :class:`Antagonist`, the trained antagonist as a
  ``Scheduler``, and its checkpoint (:func:`save_antagonist` / :func:`load_antagonist`);
* :mod:`~cpjax.attacks.antagonist.evaluate`: attacked episodes through the episode driver
  (:func:`evaluate`, :func:`evaluate_budgets`).

The evaluation protocol (test seeds, matched random-timing control) is ``cpjax.studies.antagonist``.

Example::

    aenv = AttackEnv(env, victim_policy, budget_n=2, mode="force")
    trainer, state, _ = train(PPOConfig(num_envs=64, total_steps=500_000), aenv, aenv.make_params(victim_params))
    antagonist, ant_params = export_antagonist(trainer, state)
    m, _ = evaluate(antagonist, ant_params, env, env.default_params, victim_policy, victim_params)
"""

from cpjax.attacks.antagonist.env import (
    MODES,
    NUM_BUDGET_FEATURES,
    AttackActionSpace,
    AttackEnv,
    AttackEnvParams,
    AttackEnvState,
    antagonist_head,
    budget_features,
)
from cpjax.attacks.antagonist.evaluate import evaluate, evaluate_budgets, stack_params
from cpjax.attacks.antagonist.scheduler import Antagonist, AntagonistParams, load_antagonist, save_antagonist
from cpjax.attacks.antagonist.train import budget_slice, export_antagonist, train, train_budgets

__all__ = [
    "NUM_BUDGET_FEATURES",
    "MODES",
    "budget_features",
    "AttackActionSpace",
    "AttackEnvParams",
    "AttackEnvState",
    "AttackEnv",
    "antagonist_head",
    "AntagonistParams",
    "Antagonist",
    "train",
    "train_budgets",
    "budget_slice",
    "stack_params",
    "export_antagonist",
    "save_antagonist",
    "load_antagonist",
    "evaluate",
    "evaluate_budgets",
]
