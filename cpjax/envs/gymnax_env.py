"""A gymnax env behind the cpjax ``Env`` protocol (``make("gymnax:CartPole-v1")``; see ``cpjax.envs.worlds``).

gymnax's ``reset_env`` and ``step_env`` are called as they are: the adapter's reset and step return
what gymnax's own ``reset`` and ``step`` return (flattened to float32), except that nothing resets on
``done``: gymnax's auto-reset is left out, so a fork of a state steps into its own future.
Termination (``info["crashed"]``) is gymnax's ``terminated`` (which, from gymnax 1.0, never includes the
time limit); the step limit is ``WorldParams.max_steps`` (default: gymnax's ``max_steps_in_episode``).
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.envs.worlds import WorldParams, flat, space_of, strong
from cpjax.types import Array, PRNGKey


@flax.struct.dataclass
class GymnaxState:
    """gymnax's state, the observation it was reached with and the steps since reset."""

    inner: Any
    obs: Array  # [obs_dim] float32
    t: Array  # int32


class GymnaxWorld:
    """A gymnax ``Environment`` as a pure, unbatched cpjax ``Env``.

    Args:
      env: a gymnax env id (``gymnax.registered_envs``) or a gymnax ``Environment``.
      params: the env's parameters (default: gymnax's ``default_params``).
      name: the cpjax name (default ``gymnax:ID``).
      **kwargs: to ``gymnax.make`` (with an id).
    Raises:
      ValueError: an action box with per-dimension bounds.
    """

    jittable = True

    def __init__(self, env: Any, params: Any = None, name: str = "", **kwargs: Any):
        if isinstance(env, str):
            import gymnax

            name = name or f"gymnax:{env}"
            env, default = gymnax.make(env, **kwargs)
            params = default if params is None else params
        self.gymnax_env = env
        self._params = env.default_params if params is None else params
        self.name = name or f"gymnax:{env.name}"
        self.action_space = space_of(env.action_space(self._params), self.name)
        obs = jax.eval_shape(env.reset_env, jax.random.key(0), self._params)[0]
        self.obs_dim = int(np.prod(obs.shape))
        try:  # the observation box, where gymnax gives one (a perturbation stays inside it)
            box = env.observation_space(self._params)
            self.obs_low = np.ravel(np.broadcast_to(np.asarray(box.low, np.float32), obs.shape))
            self.obs_high = np.ravel(np.broadcast_to(np.asarray(box.high, np.float32), obs.shape))
        except (AttributeError, NotImplementedError, TypeError, ValueError):
            pass

    def __repr__(self) -> str:
        return f"GymnaxWorld({self.name!r}, obs_dim={self.obs_dim}, action_space={self.action_space!r})"

    @property
    def default_params(self) -> WorldParams:
        return WorldParams(env=self._params, max_steps=int(self._params.max_steps_in_episode))

    def reset(self, key: PRNGKey, params: WorldParams) -> tuple[Array, GymnaxState]:
        """gymnax's reset: obs ``[obs_dim]`` and the state (``t = 0``)."""
        obs, inner = self.gymnax_env.reset_env(key, params.env)
        obs, inner = flat(obs), strong(inner)
        return obs, GymnaxState(inner=inner, obs=obs, t=jnp.zeros((), jnp.int32))

    def step(self, key: PRNGKey, state: GymnaxState, action: Array, params: WorldParams):
        """gymnax's ``step_env`` (no auto-reset): obs, state, reward, done and info with ``crashed``,
        ``truncated``, ``t`` and gymnax's own entries.  A continuous action is clipped into the box."""
        if not self.action_space.discrete:
            action = self.action_space.clip(jnp.asarray(action, jnp.float32))
        obs, inner, reward, terminated, info = self.gymnax_env.step_env(key, state.inner, action, params.env)
        obs, inner, t = flat(obs), strong(inner, state.inner), state.t + 1
        crashed = jnp.asarray(terminated, bool)
        truncated = (t >= params.max_steps) & ~crashed
        info = {**info, "crashed": crashed, "truncated": truncated, "t": t}
        reward = jnp.asarray(reward, jnp.float32)
        return obs, GymnaxState(inner=inner, obs=obs, t=t), reward, crashed | truncated, info

    def observe(self, state: GymnaxState, params: WorldParams) -> Array:
        del params
        return state.obs
