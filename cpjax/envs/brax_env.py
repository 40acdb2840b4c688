"""A Brax env behind the cpjax ``Env`` protocol (``make("brax:ant")``; see ``cpjax.envs.worlds``).

Brax's own ``reset(key)`` and ``step(state, action)`` are called as they are, with Brax's default
backend unless told (``make("brax:ant", backend="mjx")``); there is no auto-reset.  Termination
(``info["crashed"]``) is Brax's ``done`` bit; the step limit is ``WorldParams.max_steps`` (1000, Brax's
``episode_length``).  Actions are ``BoxSpace(action_size, -1, 1)``, clipped.  The four MuJoCo tasks
cpjax ships victims for (``hopper`` etc., ``cpjax.envs.mujoco``) are the same physics with cpjax's
own conventions; ``brax:hopper`` is Brax's env as Brax gives it.
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.envs.worlds import WorldParams, flat, strong
from cpjax.types import Array, BoxSpace, PRNGKey


@flax.struct.dataclass
class BraxState:
    """Brax's ``State`` (physics, obs, reward, done, metrics, info) and the steps since reset."""

    brax_state: Any
    t: Array  # int32


class BraxWorld:
    """A Brax env as a pure, unbatched cpjax ``Env``.

    Args:
      env: a name Brax registers (``brax.envs.get_environment``) or a Brax env.
      name: the cpjax name (default ``brax:NAME``).
      **kwargs: to the Brax env's constructor (with a name).
    Raises:
      ValueError: an env whose observation is not one array (a dict of them).
    """

    jittable = True

    def __init__(self, env: Any, name: str = "", **kwargs: Any):
        if isinstance(env, str):
            from brax import envs

            name = name or f"brax:{env}"
            env = envs.get_environment(env, **kwargs)
        self.brax_env = env
        self.name = name or f"brax:{type(env).__name__}"
        shapes = jax.eval_shape(env.reset, jax.random.key(0))
        if not hasattr(shapes.obs, "shape"):
            raise ValueError(f"env {self.name!r}: its observation is a {type(shapes.obs).__name__}, not one array")
        self.obs_dim = int(np.prod(shapes.obs.shape))
        self.action_space = BoxSpace(int(env.action_size), -1.0, 1.0)

    def __repr__(self) -> str:
        return f"BraxWorld({self.name!r}, obs_dim={self.obs_dim}, act_dim={self.action_space.act_dim})"

    @property
    def default_params(self) -> WorldParams:
        return WorldParams(env=None, max_steps=1000)

    def reset(self, key: PRNGKey, params: WorldParams) -> tuple[Array, BraxState]:
        """Brax's reset: obs ``[obs_dim]`` and the state (``t = 0``)."""
        del params
        s = strong(self.brax_env.reset(key))
        return flat(s.obs), BraxState(brax_state=s, t=jnp.zeros((), jnp.int32))

    def step(self, key: PRNGKey, state: BraxState, action: Array, params: WorldParams):
        """Brax's step (the key is unused: Brax steps deterministically): obs, state, reward, done and info
        with ``crashed``, ``truncated``, ``t`` and Brax's metrics."""
        del key
        action = self.action_space.clip(jnp.asarray(action, jnp.float32))
        prev = state.brax_state
        # brax updates metrics in place: hand it copies so the caller's state stays untouched
        nxt = self.brax_env.step(prev.replace(metrics=dict(prev.metrics), info=dict(prev.info)), action)
        # brax leaves some leaves as Python floats (weak types): give each its input's dtype, so a scan
        # carry keeps its type and a jitted step is not retraced on its own output
        nxt = strong(nxt, prev)
        t = state.t + 1
        crashed = nxt.done > 0.5
        truncated = (t >= params.max_steps) & ~crashed
        info = {**nxt.metrics, "crashed": crashed, "truncated": truncated, "t": t}
        return flat(nxt.obs), BraxState(brax_state=nxt, t=t), nxt.reward, crashed | truncated, info

    def observe(self, state: BraxState, params: WorldParams) -> Array:
        del params
        return flat(state.brax_state.obs)
