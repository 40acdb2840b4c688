"""cpjax: when and how to attack a trained deep-RL agent, in JAX.

The names a user needs, importable from the top::

    import cpjax
    env = cpjax.make("driving")
    policy, victim_params, _ = cpjax.load_victim(cpjax.shipped("driving", "victim"), env)

Each name is imported on first use (``import cpjax`` itself loads nothing heavy); its home module
is in ``_PUBLIC``.  The full reference: docs/api.md.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# public name -> the module that defines it (the floor it lives on)
_PUBLIC: dict[str, str] = {
    # worlds
    "make": "cpjax.envs",
    "get_divergence": "cpjax.divergences",
    # victims and prediction models (shipped checkpoints, or your own: load_any_victim's module:factory)
    "shipped": "cpjax.zoo",
    "load_victim": "cpjax.zoo",
    "load_any_victim": "cpjax.zoo",
    "load_model": "cpjax.zoo",
    # the Critical Point attack and a planner (others: cpjax.planners)
    "CPConfig": "cpjax.attacks.critical_point",
    "CPParams": "cpjax.attacks.critical_point",
    "CriticalPoint": "cpjax.attacks.critical_point",
    "Enumerate": "cpjax.planners.enumerate",
    "steering_grid": "cpjax.planners.enumerate",
    # perturbations and attacked episodes
    "build_perturbation": "cpjax.zoo",
    "build_cp_attack": "cpjax.zoo",
    "EpisodeConfig": "cpjax.attacks.episode",
    "AttackParams": "cpjax.attacks.episode",
    "make_episode_fn": "cpjax.attacks.episode",
    # the evaluation protocol
    "Seeds": "cpjax.protocol.study",
    "Study": "cpjax.protocol.study",
}

__all__ = sorted(_PUBLIC)


def __getattr__(name: str) -> Any:
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'cpjax' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # imported once
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
