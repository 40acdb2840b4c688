"""The trained PPO actor as a victim policy (:func:`export_policy`) and PPO's full train state on disk
(:func:`save_checkpoint`, :func:`load_checkpoint`); the trainer is :mod:`cpjax.agents.ppo.train`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from cpjax.agents.common import load_train_state, save_train_state
from cpjax.agents.distributions import DiagGaussian
from cpjax.agents.networks import NetworkPolicy
from cpjax.agents.ppo.networks import VictimActor, victim_variables
from cpjax.types import BoxSpace, Params

if TYPE_CHECKING:  # the trainer's types, for the annotations only (train.py imports this module)
    from cpjax.agents.ppo.train import PPOState, PPOTrainer


# --------------------------------------------------------------------------------------- export
def export_policy(trainer: PPOTrainer, state: PPOState) -> tuple[NetworkPolicy, Params]:
    """The trained actor as a deterministic ``NetworkPolicy`` on *raw* observations.

    The module is ``VictimActor``: it normalises inside (when ``normalize_obs``), so
    ``policy.output(params, raw_obs)`` is logits (discrete) or ``tanh``-squashed mean (continuous),
    differentiable in ``raw_obs``; ``policy.act`` equals the mode the evaluation uses.

    Raises:
      TypeError: the head is not representable (a joint head, a non-tanh Gaussian, or a Gaussian
        box that differs from the env's action space).
    """
    cfg, space = trainer.config, trainer.env.action_space
    module = VictimActor(actor=trainer.networks.actor, normalize=cfg.normalize_obs)
    stats = state.obs_stats
    params = victim_variables(
        state.params["actor"],
        stats.mean if cfg.normalize_obs else None,
        stats.std if cfg.normalize_obs else None,
    )
    dummy = jnp.zeros((trainer.env.obs_dim,))
    jax.eval_shape(module.apply, params, dummy)  # TypeError for a head NetworkPolicy can't hold
    dist = jax.eval_shape(lambda p: trainer.networks.actor.apply(p, dummy), state.params["actor"])
    if isinstance(space, BoxSpace) != isinstance(dist, DiagGaussian):
        raise TypeError(f"cannot export a {type(dist).__name__} head for action space {space}")
    if isinstance(space, BoxSpace) and (dist.low, dist.high) != (space.low, space.high):
        raise TypeError(
            f"cannot export: the head's box [{dist.low}, {dist.high}] differs from the action "
            f"space [{space.low}, {space.high}]"
        )
    return NetworkPolicy(module, space), params


# ---------------------------------------------------------------------------------- checkpoints
def save_checkpoint(
    path: str | Path, trainer: PPOTrainer, state: PPOState, extra: dict | None = None
) -> None:
    """Save the full train state (``NAME.msgpack`` + ``NAME.json`` manifest)."""
    it = int(state.iteration)
    save_train_state(
        path,
        state,
        algo="ppo",
        env_name=trainer.env.name,
        config=trainer.config,
        extra={"iteration": it, "env_steps": it * trainer.config.steps_per_iter, **(extra or {})},
    )


def load_checkpoint(path: str | Path, trainer: PPOTrainer) -> PPOState:
    """Load a state saved by :func:`save_checkpoint`; training resumes at its iteration.

    Raises:
      cpjax.checkpoint.CheckpointError: different algo/env/config, or mismatched arrays.
    """
    state, _ = load_train_state(
        path,
        lambda: trainer.init(jax.random.key(0)),
        algo="ppo",
        env_name=trainer.env.name,
        config=trainer.config,
    )
    return state
