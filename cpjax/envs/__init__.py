"""Environments: pure, unbatched, gymnax-style (see ``cpjax.types.Env``).

``make(name)`` is the one entry point the CLI and experiments use.  Besides cpjax's own names it takes
any gymnax or Brax env (``gymnax:CartPole-v1``, ``brax:ant``) and a user's own jittable env
(``module:factory``): ``cpjax.envs.worlds``, whose ``list_worlds()`` names them.
"""

from __future__ import annotations

from typing import Any

DRIVING = ("driving", "driving-discrete")
MUJOCO = ("inverted_pendulum", "hopper", "halfcheetah", "walker2d")
ENV_NAMES = DRIVING + MUJOCO
ATARI = ("pong", "breakout")  # the real games (ale-py): host envs, not jittable (not in ENV_NAMES)
ATARI_JAX = ("pong-jax", "breakout-jax")  # jaxatari's ports behind the same preprocessing: jittable
# The robustness literature's L-inf budgets on the normalised observation (|delta_i| <= eps * std_i):
# Hopper, Walker2d, HalfCheetah from SA-PPO / ATLA / PA-AD; InvertedPendulum from SA-DDPG's
# config/InvertedPendulum_vanilla.json (test_config.attack_params.eps = 0.3).
LITERATURE_EPS = {"inverted_pendulum": 0.3, "hopper": 0.075, "walker2d": 0.05, "halfcheetah": 0.15}


def make(name: str, **kwargs: Any):
    """Build an environment by name.

    Args:
      name: one of ``ENV_NAMES``: ``driving`` (continuous steering), ``driving-discrete``
        (7 steering actions), or a MuJoCo task through Brax/MJX; or a world of ``cpjax.envs.worlds``:
        ``gymnax:ID``, ``brax:NAME``, ``module:factory``.
      **kwargs: forwarded to the environment's constructor.
    Raises:
      ValueError: for an unknown name, listing the allowed ones.
    """
    if name == "driving":
        from cpjax.envs.driving import DrivingEnv

        return DrivingEnv(**kwargs)
    if name == "driving-discrete":
        from cpjax.envs.driving import DrivingEnv

        kwargs.setdefault("discrete_actions", 7)
        return DrivingEnv(**kwargs)
    if name == "torcs":  # the real TORCS: numpy in and out, not jittable (not in ENV_NAMES)
        from cpjax.envs.torcs import TorcsEnv

        return TorcsEnv(**kwargs)
    if name in ATARI:  # ALE (ale-py): numpy in and out, not jittable (not in ENV_NAMES)
        from cpjax.envs.atari import AtariEnv

        return AtariEnv(name, **kwargs)
    if name in ATARI_JAX:
        from cpjax.envs.jaxatari_fork import JaxAtariEnv

        return JaxAtariEnv(name.removesuffix("-jax"), **kwargs)
    if name in MUJOCO:
        from cpjax.envs.mujoco import MujocoEnv

        return MujocoEnv(name, **kwargs)
    from cpjax.envs import worlds

    if worlds.is_world(name):
        return worlds.make_world(name, **kwargs)
    raise ValueError(f"unknown env {name!r}; allowed: {', '.join(ENV_NAMES)}, gymnax:ID, brax:NAME, module:factory")
