"""Pure wrappers over any ``cpjax.types.Env``, and the helper that batches one over B instances.

Every wrapper is itself an unbatched ``Env`` (same ``reset``/``step``/``observe`` signatures) whose
state is a ``flax.struct.dataclass``; batch with :class:`VecEnv` (``jax.vmap``) at the edge.  The
usual training stack is::

    env = EpisodeStats(AutoReset(TimeLimit(base, max_steps)))   # TimeLimit only if base has none
    venv = VecEnv(env, num_envs)

Info conventions (keys are the same on every step, so the info dict can be a ``lax.scan`` output):

* ``info["truncated"]``: bool, the episode ended by a time limit, not by a real termination; an
  env that never truncates may omit it, :class:`AutoReset` then adds ``False``.
* :class:`AutoReset` adds ``info["terminated"] = done & ~truncated`` (bootstrap with ``0`` there)
  and ``info["final_obs"]``: the observation the step reached *before* any reset, which is what a
  learner bootstraps from.  The returned obs/state are those of a fresh reset whenever ``done``.
* :class:`EpisodeStats` adds ``info["episode_return"]``/``info["episode_length"]``: the running
  totals of the episode that includes this step (so on a ``done`` step, the finished episode's).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

from cpjax.types import ActionSpace, Array, Env, PRNGKey, PyTree

__all__ = [
    "Wrapper",
    "TimeLimit",
    "TimeLimitState",
    "AutoReset",
    "EpisodeStats",
    "EpisodeStatsState",
    "TrackReturn",
    "TrackReturnState",
    "VecEnv",
    "tree_where",
]


def tree_where(cond: Array, x: PyTree, y: PyTree) -> PyTree:
    """Leafwise ``jnp.where(cond, x, y)`` for two pytrees of the same structure (scalar ``cond``)."""
    return jax.tree_util.tree_map(lambda a, b: jnp.where(cond, a, b), x, y)


@dataclasses.dataclass(frozen=True)
class Wrapper:
    """Base wrapper: delegates everything to ``env``.  Frozen and hashable (a valid jit static)."""

    env: Env

    @property
    def name(self) -> str:
        return self.env.name

    @property
    def obs_dim(self) -> int:
        return self.env.obs_dim

    @property
    def action_space(self) -> ActionSpace:
        return self.env.action_space

    @property
    def default_params(self) -> PyTree:
        return self.env.default_params

    @property
    def unwrapped(self) -> Env:
        return self.env.unwrapped if isinstance(self.env, Wrapper) else self.env

    def reset(self, key: PRNGKey, params: PyTree) -> tuple[Array, PyTree]:
        return self.env.reset(key, params)

    def step(
        self, key: PRNGKey, state: PyTree, action: Array, params: PyTree
    ) -> tuple[Array, PyTree, Array, Array, dict]:
        return self.env.step(key, state, action, params)

    def observe(self, state: PyTree, params: PyTree) -> Array:
        return self.env.observe(state, params)


# ------------------------------------------------------------------------------------- time limit
@flax.struct.dataclass
class TimeLimitState:
    env_state: Any
    t: Array  # int32 steps taken in this episode


@dataclasses.dataclass(frozen=True)
class TimeLimit(Wrapper):
    """Ends an episode after ``max_steps`` steps with ``done=True`` and ``info["truncated"]=True``."""

    max_steps: int = 1000

    def __post_init__(self):
        if self.max_steps < 1:
            raise ValueError(f"TimeLimit max_steps must be >= 1, got {self.max_steps}")

    def reset(self, key: PRNGKey, params: PyTree) -> tuple[Array, TimeLimitState]:
        obs, s = self.env.reset(key, params)
        return obs, TimeLimitState(env_state=s, t=jnp.zeros((), jnp.int32))

    def step(
        self, key: PRNGKey, state: TimeLimitState, action: Array, params: PyTree
    ) -> tuple[Array, TimeLimitState, Array, Array, dict]:
        obs, s, reward, done, info = self.env.step(key, state.env_state, action, params)
        done = jnp.asarray(done, bool)
        t = state.t + 1
        timeout = t >= self.max_steps
        inner_trunc = jnp.asarray(info.get("truncated", False), bool)
        truncated = (inner_trunc & done) | (timeout & ~(done & ~inner_trunc))
        info = {**info, "truncated": truncated}
        return obs, TimeLimitState(env_state=s, t=t), reward, done | timeout, info

    def observe(self, state: TimeLimitState, params: PyTree) -> Array:
        return self.env.observe(state.env_state, params)


# ------------------------------------------------------------------------------------- auto reset
@dataclasses.dataclass(frozen=True)
class AutoReset(Wrapper):
    """Resets on ``done``: returns the fresh episode's obs/state, the finished step's reward/done.

    The state is the wrapped env's own state (no extra fields).  Adds ``info["final_obs"]``
    ``[obs_dim]``, ``info["terminated"]`` and ``info["truncated"]`` (see the module docstring).  A
    reset is computed on every step and selected with ``jnp.where`` (the gymnax way: branch-free
    under ``vmap``).
    """

    def step(
        self, key: PRNGKey, state: PyTree, action: Array, params: PyTree
    ) -> tuple[Array, PyTree, Array, Array, dict]:
        k_step, k_reset = jax.random.split(key)
        obs, s, reward, done, info = self.env.step(k_step, state, action, params)
        done = jnp.asarray(done, bool)
        truncated = jnp.asarray(info.get("truncated", False), bool) & done
        obs_reset, s_reset = self.env.reset(k_reset, params)
        info = {
            **info,
            "final_obs": obs,
            "terminated": done & ~truncated,
            "truncated": truncated,
        }
        return (
            jnp.where(done, obs_reset, obs),
            tree_where(done, s_reset, s),
            reward,
            done,
            info,
        )


# ----------------------------------------------------------------------------- episode statistics
@flax.struct.dataclass
class EpisodeStatsState:
    env_state: Any
    episode_return: Array  # float32 running return of the current episode
    episode_length: Array  # int32 running length of the current episode
    last_return: Array  # float32 return of the last completed episode (0 before any)
    last_length: Array  # int32 length of the last completed episode (0 before any)
    episodes: Array  # int32 number of completed episodes


@dataclasses.dataclass(frozen=True)
class EpisodeStats(Wrapper):
    """Keeps running and last-completed episode return/length in the state.

    Put it outside :class:`AutoReset` so the counters see the finished episode's ``done``.
    """

    def reset(self, key: PRNGKey, params: PyTree) -> tuple[Array, EpisodeStatsState]:
        obs, s = self.env.reset(key, params)
        z, zi = jnp.zeros(()), jnp.zeros((), jnp.int32)
        return obs, EpisodeStatsState(s, z, zi, z, zi, zi)

    def step(
        self, key: PRNGKey, state: EpisodeStatsState, action: Array, params: PyTree
    ) -> tuple[Array, EpisodeStatsState, Array, Array, dict]:
        obs, s, reward, done, info = self.env.step(key, state.env_state, action, params)
        done = jnp.asarray(done, bool)
        ret = state.episode_return + reward
        length = state.episode_length + 1
        new = EpisodeStatsState(
            env_state=s,
            episode_return=jnp.where(done, 0.0, ret),
            episode_length=jnp.where(done, 0, length),
            last_return=jnp.where(done, ret, state.last_return),
            last_length=jnp.where(done, length, state.last_length),
            episodes=state.episodes + done.astype(jnp.int32),
        )
        info = {**info, "episode_return": ret, "episode_length": length}
        return obs, new, reward, done, info

    def observe(self, state: EpisodeStatsState, params: PyTree) -> Array:
        return self.env.observe(state.env_state, params)


# ---------------------------------------------------------------------------- return so far
@flax.struct.dataclass
class TrackReturnState:
    env_state: Any
    ret: Array  # float32 reward accumulated since reset, up to the step that ended the episode
    ended: Array  # bool: the episode has ended (later rewards are not counted)


@dataclasses.dataclass(frozen=True)
class TrackReturn(Wrapper):
    """Keeps the reward accumulated since reset in the state (``state.ret``), frozen once ``done``.

    What ``cpjax.divergences.return_drop`` reads off a simulator fork: the return its look-ahead
    lost.  Any other attribute of the wrapped env (``obs_low``, ``jittable``, ...) reads through.
    """

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset(self, key: PRNGKey, params: PyTree) -> tuple[Array, TrackReturnState]:
        obs, s = self.env.reset(key, params)
        return obs, TrackReturnState(env_state=s, ret=jnp.zeros((), jnp.float32), ended=jnp.bool_(False))

    def step(
        self, key: PRNGKey, state: TrackReturnState, action: Array, params: PyTree
    ) -> tuple[Array, TrackReturnState, Array, Array, dict]:
        obs, s, reward, done, info = self.env.step(key, state.env_state, action, params)
        ret = state.ret + jnp.where(state.ended, 0.0, jnp.asarray(reward, jnp.float32))
        new = TrackReturnState(env_state=s, ret=ret, ended=state.ended | jnp.asarray(done, bool))
        return obs, new, reward, done, info

    def observe(self, state: TrackReturnState, params: PyTree) -> Array:
        return self.env.observe(state.env_state, params)


# ------------------------------------------------------------------------------------ vectorised
@dataclasses.dataclass(frozen=True)
class VecEnv:
    """``num_envs`` copies of an unbatched env, stepped together with ``jax.vmap``.

    Not an ``Env`` itself (everything gains a leading ``[B]`` axis); this is the edge where
    single-instance code gets batched.  ``params`` are shared by all copies.
    """

    env: Env
    num_envs: int

    def __post_init__(self):
        if self.num_envs < 1:
            raise ValueError(f"VecEnv num_envs must be >= 1, got {self.num_envs}")

    def reset(self, key: PRNGKey, params: PyTree) -> tuple[Array, PyTree]:
        """Reset all copies.

        Returns:
          obs: ``[B, obs_dim]`` and the batched state (every leaf gains a leading ``[B]``).
        """
        keys = jax.random.split(key, self.num_envs)
        return jax.vmap(self.env.reset, in_axes=(0, None))(keys, params)

    def step(
        self, key: PRNGKey, state: PyTree, action: Array, params: PyTree
    ) -> tuple[Array, PyTree, Array, Array, dict]:
        """Step all copies.

        Args:
          key: one key, split into ``B``.
          state: batched state.
          action: ``[B, *action_shape]`` (or any pytree with a leading ``[B]`` axis).
        Returns:
          obs ``[B, obs_dim]``, state, reward ``[B]``, done ``[B]``, info (leaves ``[B, ...]``).
        """
        keys = jax.random.split(key, self.num_envs)
        return jax.vmap(self.env.step, in_axes=(0, 0, 0, None))(keys, state, action, params)

    def observe(self, state: PyTree, params: PyTree) -> Array:
        return jax.vmap(self.env.observe, in_axes=(0, None))(state, params)
