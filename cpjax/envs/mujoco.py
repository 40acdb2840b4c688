"""MuJoCo locomotion tasks (brax envs on the MJX backend) behind the cpjax ``Env`` protocol.

``MujocoEnv(name)`` wraps ``brax.envs.get_environment(name, backend="mjx")`` as a pure, unbatched,
gymnax-style environment::

    env = MujocoEnv("hopper")
    params = env.default_params
    obs, state = env.reset(key, params)
    obs, state, reward, done, info = env.step(key, state, action, params)

There is no auto-reset: once ``done`` is true the caller resets (stepping a finished state just keeps
integrating the physics).  ``state`` is a ``MujocoState`` holding the whole brax ``State`` whose
``pipeline_state`` is the MJX ``Data``: the complete physics state.  Because it is a pytree it can be
copied K times by broadcasting (``fork``), which is how the Critical Point attack's *simulator*
predictor evaluates K candidate attack sequences from the current state: it vmaps ``env.step`` over
``fork(state, K)``.  MuJoCo's dynamics are deterministic, so every copy stepped with the same action
gives the same result.

Observation layouts (those of brax, which drops the x position of the root):

=================  ====  ============================================================================
env                dim   layout
=================  ====  ============================================================================
inverted_pendulum     4  [cart x, pole angle (rad, 0 = upright), cart x vel, pole angular vel]
hopper               11  [torso z, torso pitch, thigh, leg, foot,  vx, vz, pitch vel, 3 joint vels]
walker2d             17  [torso z, torso pitch, 3 right + 3 left joint angles,  vx, vz, pitch vel,
                          6 joint vels]
halfcheetah          17  [rootz (torso z - 0.7), torso pitch, 6 joint angles,  vx, vz, pitch vel,
                          6 joint vels]
=================  ====  ============================================================================

For hopper and walker2d ``obs[0]`` is the world height of the torso body and ``obs[1]`` its pitch:
exactly the two numbers brax's health check reads, and brax clips their velocities to [-10, 10].

Termination (``info["crashed"]``) is brax's own ``done`` bit, unchanged:

* inverted_pendulum: ``|pole angle| > 0.2`` rad;
* hopper: not (``torso z > 0.7`` and ``|pitch| < 0.2`` and every joint angle/velocity in (-100, 100));
* walker2d: not (``0.8 < torso z < 2.0`` and ``|pitch| < 1.0``);
* halfcheetah: never.

On top of that the wrapper counts steps and truncates at ``params.max_steps`` (``info["truncated"]``,
never true on the step that crashes), and ``done = crashed | truncated``.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.types import Array, BoxSpace, PRNGKey, PyTree

__all__ = [
    "ENV_NAMES",
    "MujocoEnv",
    "MujocoParams",
    "MujocoState",
    "canonical_name",
    "fork",
    "take",
]


# ------------------------------------------------------------------------------------ env table
@dataclasses.dataclass(frozen=True)
class _Spec:
    """What cpjax needs to know about one brax env beyond what brax exposes."""

    brax_name: str
    gym_name: str
    obs_names: tuple[str, ...]
    reset_noise_scale: float  # brax's default half-width of the reset noise
    qvel_noise: str  # "uniform": U(-s, s) like the qpos noise; "normal": s * N(0, 1)
    velocity_clip: float | None  # brax clips the observed velocities to [-c, c]
    num_positions: int  # the leading obs entries that are positions; the rest are velocities


_HOPPER_JOINTS = ("thigh", "leg", "foot")
_WALKER_JOINTS = ("thigh", "leg", "foot", "thigh_left", "leg_left", "foot_left")
_CHEETAH_JOINTS = ("bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot")


def _vels(*names: str) -> tuple[str, ...]:
    return tuple(f"{n}_vel" for n in names)


_SPECS: dict[str, _Spec] = {
    "inverted_pendulum": _Spec(
        brax_name="inverted_pendulum",
        gym_name="InvertedPendulum",
        obs_names=("cart_x", "pole_angle", "cart_x_vel", "pole_angle_vel"),
        reset_noise_scale=0.01,
        qvel_noise="uniform",
        velocity_clip=None,
        num_positions=2,
    ),
    "hopper": _Spec(
        brax_name="hopper",
        gym_name="Hopper",
        obs_names=("torso_z", "torso_pitch", *_HOPPER_JOINTS)
        + _vels("x", "z", "pitch", *_HOPPER_JOINTS),
        reset_noise_scale=5e-3,
        qvel_noise="uniform",
        velocity_clip=10.0,
        num_positions=5,
    ),
    "walker2d": _Spec(
        brax_name="walker2d",
        gym_name="Walker2d",
        obs_names=("torso_z", "torso_pitch", *_WALKER_JOINTS)
        + _vels("x", "z", "pitch", *_WALKER_JOINTS),
        reset_noise_scale=5e-3,
        qvel_noise="uniform",
        velocity_clip=10.0,
        num_positions=8,
    ),
    "halfcheetah": _Spec(
        brax_name="halfcheetah",
        gym_name="HalfCheetah",
        obs_names=("rootz", "torso_pitch", *_CHEETAH_JOINTS)
        + _vels("x", "z", "pitch", *_CHEETAH_JOINTS),
        reset_noise_scale=0.1,
        qvel_noise="normal",
        velocity_clip=None,
        num_positions=8,
    ),
}

ENV_NAMES: tuple[str, ...] = tuple(_SPECS)


def _alias_key(name: str) -> str:
    """``"Half_Cheetah-v4" -> "halfcheetah"``: lower case, no ``-vN`` suffix, no ``-``/``_``/spaces."""
    return re.sub(r"[-_ ]", "", re.sub(r"-v\d+$", "", name.strip().lower()))


_ALIASES: dict[str, str] = {
    _alias_key(alias): name for name, spec in _SPECS.items() for alias in (name, spec.gym_name)
}


def canonical_name(name: str) -> str:
    """Maps a task name or a gym-style alias to the brax name, e.g. ``"Hopper-v4" -> "hopper"``.

    Accepted: ``inverted_pendulum``, ``hopper``, ``halfcheetah``, ``walker2d`` and the gym names
    ``InvertedPendulum``, ``Hopper``, ``HalfCheetah``, ``Walker2d`` (case, ``_``/``-`` and a trailing
    ``-vN`` are ignored).

    Raises:
      ValueError: naming the value and listing the allowed names.
    """
    if isinstance(name, str) and _alias_key(name) in _ALIASES:
        return _ALIASES[_alias_key(name)]
    allowed = ", ".join(f"{n!r} ({s.gym_name!r})" for n, s in _SPECS.items())
    raise ValueError(f"unknown MuJoCo env {name!r}; expected one of: {allowed}")


# ---------------------------------------------------------------------------------- state/params
@flax.struct.dataclass
class MujocoParams:
    """Traced environment parameters (sweepable without recompiling).

    Take them from ``env.default_params``: the default noise scale depends on the task.

    Attributes:
      max_steps: episode length; the step that reaches it is ``truncated``.
      reset_noise_scale: half-width ``s`` of the reset noise.  ``reset`` draws ``qpos = init_q +
        U(-s, s)`` and ``qvel = U(-s, s)`` (halfcheetah: ``qvel = s * N(0, 1)``), exactly as brax does;
        at the env's default value ``reset`` reproduces ``brax_env.reset(key)`` bit for bit.
    """

    max_steps: int = 1000  # traced: an int32 scalar under jit
    reset_noise_scale: float = 5e-3


@flax.struct.dataclass
class MujocoState:
    """The full environment state: brax's ``State`` (physics included) plus a step counter.

    Attributes:
      brax_state: the brax ``State``; ``brax_state.pipeline_state`` is the MJX ``Data``.
      t: int32 scalar, steps taken since reset.
    """

    brax_state: Any
    t: Array

    @property
    def pipeline_state(self) -> Any:
        """The MJX physics state (``qpos``, ``qvel``, contacts, ...)."""
        return self.brax_state.pipeline_state


# ------------------------------------------------------------------------------------------ env
class MujocoEnv:
    """A brax/MJX locomotion task as a pure, unbatched cpjax ``Env``.

    Args:
      name: ``inverted_pendulum``, ``hopper``, ``halfcheetah``, ``walker2d`` or a gym-style alias
        (``InvertedPendulum``, ``Hopper``, ``HalfCheetah``, ``Walker2d``).
      **brax_kwargs: passed to the brax env's constructor (e.g. ``ctrl_cost_weight``).  Changing the
        health ranges changes termination but not the thresholds of ``cpjax.divergences``.

    Attributes:
      name: the canonical (brax) task name.
      obs_dim: observation size.
      action_space: ``BoxSpace(act_dim, -1, 1)``; actions are clipped into it (MuJoCo's actuators clamp
        the control to the same range anyway).
      obs_names: ``[obs_dim]`` name of each observation entry.
      obs_low, obs_high: ``[obs_dim]`` float32 numpy bounds the observation cannot leave: brax's
        velocity clip for hopper/walker2d, ``-inf``/``inf`` everywhere else.  Use them to keep a
        perturbed observation inside the valid set.
      dt: control time step in seconds (the physics substeps are brax's ``n_frames``).
      brax_env: the wrapped brax env.
    """

    def __init__(self, name: str, **brax_kwargs: Any):
        self.name = canonical_name(name)
        self._spec = _SPECS[self.name]
        from brax import envs as brax_envs  # heavy import, only when an env is built

        self.brax_env = brax_envs.get_environment(
            self._spec.brax_name, backend="mjx", **brax_kwargs
        )
        # brax's ``observation_size`` runs an eager (slow) reset; tracing it once is enough.
        shapes = jax.eval_shape(self.brax_env.reset, jax.random.PRNGKey(0))
        self._extras = (shapes.metrics, shapes.info)  # dtype/shape of brax's metrics and info
        self.obs_dim = int(shapes.obs.shape[-1])
        self.action_space = BoxSpace(int(self.brax_env.action_size), -1.0, 1.0)
        self.obs_names = self._spec.obs_names
        assert len(self.obs_names) == self.obs_dim, (self.name, self.obs_dim)

        high = np.full((self.obs_dim,), np.inf, np.float32)
        if self._spec.velocity_clip is not None:
            high[self._spec.num_positions :] = self._spec.velocity_clip
        self.obs_low, self.obs_high = -high, high
        self.dt = float(self.brax_env.dt)
        self._reset_noise_scale = float(
            brax_kwargs.get("reset_noise_scale", self._spec.reset_noise_scale)
        )

    def __repr__(self) -> str:
        return f"MujocoEnv({self.name!r}, obs_dim={self.obs_dim}, act_dim={self.action_space.act_dim})"

    @property
    def default_params(self) -> MujocoParams:
        return MujocoParams(max_steps=1000, reset_noise_scale=self._reset_noise_scale)

    # ------------------------------------------------------------------------------- dynamics
    def reset(self, key: PRNGKey, params: MujocoParams) -> tuple[Array, MujocoState]:
        """Samples an initial state (brax's reset, with a traced noise scale).

        Args:
          key: PRNG key.
          params: ``MujocoParams``.
        Returns:
          obs ``[obs_dim]`` and the initial ``MujocoState`` (``t = 0``).
        """
        from brax.envs.base import State as BraxState

        env = self.brax_env
        s = jnp.asarray(params.reset_noise_scale, jnp.float32)
        _, key_q, key_qd = jax.random.split(key, 3)  # brax's split, so default noise reproduces it
        qpos = env.sys.init_q + s * jax.random.uniform(
            key_q, (env.sys.q_size(),), minval=-1.0, maxval=1.0
        )
        if self._spec.qvel_noise == "normal":
            qvel = s * jax.random.normal(key_qd, (env.sys.qd_size(),))
        else:
            qvel = s * jax.random.uniform(key_qd, (env.sys.qd_size(),), minval=-1.0, maxval=1.0)
        pipeline_state = env.pipeline_init(qpos, qvel)
        obs = env._get_obs(pipeline_state)  # pylint: disable=protected-access
        metrics, info = self._zero_extras()
        zero = jnp.zeros((), jnp.float32)
        brax_state = BraxState(pipeline_state, obs, zero, zero, metrics, info)
        return obs, MujocoState(brax_state=brax_state, t=jnp.zeros((), jnp.int32))

    def step(
        self, key: PRNGKey, state: MujocoState, action: Array, params: MujocoParams
    ) -> tuple[Array, MujocoState, Array, Array, dict]:
        """Advances one control step (``n_frames`` physics substeps); never resets.

        Args:
          key: PRNG key (unused: MuJoCo's dynamics are deterministic).
          state: one ``MujocoState``.
          action: ``[act_dim]`` in ``[-1, 1]`` (clipped).
          params: ``MujocoParams``.
        Returns:
          obs ``[obs_dim]``, the next state, reward (float32 scalar), done (bool scalar) and info with
          ``crashed`` (bool: brax's health termination), ``truncated`` (bool: reached ``max_steps``
          without crashing), ``t`` (int32: steps since reset) and brax's per-step metrics (e.g.
          ``x_velocity``).
        """
        del key
        action = self.action_space.clip(jnp.asarray(action, jnp.float32))
        prev = state.brax_state
        # brax updates ``metrics`` in place; hand it copies so the caller's state stays untouched.
        nxt = self.brax_env.step(
            prev.replace(metrics=dict(prev.metrics), info=dict(prev.info)), action
        )
        # brax leaves some entries as Python floats (weak types, e.g. the pendulum's reward and
        # ``time_out``, the hopper's ``reward_healthy``); give every leaf its input's dtype so a
        # ``lax.scan`` carry keeps its type and a jitted step is not retraced on its own output.
        nxt = jax.tree.map(lambda new, old: jnp.asarray(new, dtype=old.dtype), nxt, prev)

        t = state.t + 1
        reward = nxt.reward
        crashed = nxt.done > 0.5
        truncated = jnp.logical_and(t >= params.max_steps, jnp.logical_not(crashed))
        done = jnp.logical_or(crashed, truncated)
        info = {**nxt.metrics, "crashed": crashed, "truncated": truncated, "t": t}
        return nxt.obs, MujocoState(brax_state=nxt, t=t), reward, done, info

    def observe(self, state: MujocoState, params: MujocoParams) -> Array:
        """The observation ``[obs_dim]`` of a state (the one ``reset``/``step`` returned with it)."""
        del params
        return state.brax_state.obs

    def _zero_extras(self) -> tuple[dict, dict]:
        """Zero ``metrics`` and ``info`` dicts as brax's reset makes them (all its entries are 0)."""
        metrics, info = self._extras
        zeros = lambda tree: jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), tree)  # noqa: E731
        return zeros(metrics), zeros(info)


# --------------------------------------------------------------------------------------- forking
def fork(state: PyTree, k: int) -> PyTree:
    """Copies one (unbatched) state ``k`` times along a new leading axis; a pure pytree op.

    This is how the Critical Point attack's simulator predictor branches the true state into K
    candidate futures: it steps the copies with ``env.step`` under ``vmap``, e.g. ::

        states = fork(state, k)                                   # every leaf [k, ...]
        step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
        obs, states, reward, done, info = step(keys, states, actions, params)  # actions [k, act_dim]

    Args:
      state: any pytree of arrays, e.g. a ``MujocoState``.
      k: number of copies (static).
    Returns:
      the same pytree with every leaf broadcast to ``[k, *leaf.shape]``.
    """
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (k, *jnp.shape(x))), state)


def take(states: PyTree, i: Array | int) -> PyTree:
    """The ``i``-th copy of a batched state (the inverse of ``fork`` for one index).

    Args:
      states: a pytree whose leaves share a leading axis ``[k, ...]``.
      i: index (may be traced).
    Returns:
      the unbatched pytree ``states[i]``.
    """
    return jax.tree.map(lambda x: x[i], states)
