"""A Gymnasium env by name behind cpjax's ``Env``, with exact forks (``make("gymnasium:Hopper-v4")``).

The env is Gymnasium's own (``gymnasium.make(ID).unwrapped``), stepped on the host.  A cpjax state holds
a *snapshot*, everything the env's next steps depend on, serialised to bytes, and ``step`` restores it
before stepping, so stepping any state any number of times gives the same result: CP's simulator
predictor forks it (``SimulatorPredictor`` vmaps ``step`` over candidates; the host loops over them inside
``jax.pure_callback``).  What the snapshot holds:

* MuJoCo tasks (``Hopper``, ``Walker2d``, ``HalfCheetah``, ``Ant``, ``InvertedPendulum``, ..., v4 and v5):
  MuJoCo's integration state (``mj_getState(mjSTATE_INTEGRATION)``: time, qpos, qvel, act, the solver's
  warm start, ctrl, applied forces, mocap, ...) and the body positions ``xpos`` / ``xipos`` that some
  rewards read before stepping (Ant's, Humanoid's);
* classic control (``CartPole``, ``Pendulum``, ``Acrobot``, ``MountainCar``): ``env.state`` (and CartPole's
  ``steps_beyond_terminated``);
* Atari through Gymnasium (``ALE/Pong-v5``, ...; ale-py): ``ale.cloneState(include_rng=True)``, so sticky
  actions replay too;

and, for all, the env's ``np_random`` (its PCG64 state).  Any other env is refused with one line: cpjax
cannot restore its state exactly.  ``tests/test_gymnasium_env.py`` checks, step for step, that episodes
in cpjax (every step a restore) are Gymnasium's bit for bit, and that a fork replays exactly.

Conventions (as ``cpjax.envs.worlds``): observations flattened to float32 ``[obs_dim]``; reset draws
Gymnasium's integer seed from the key (``randint(key, 0, 2**31 - 1)``), so ``reset(key)`` is
``env.reset(seed=that)``; a continuous action is clipped into its box; ``info["crashed"]`` is Gymnasium's
``terminated``, ``info["truncated"]`` the env's own truncation or ``WorldParams.max_steps`` (default: the
registered ``max_episode_steps``, else 10000) reached without it; no auto-reset.  Not jittable in the
drivers' sense (``jittable = False``: the host loop runs its episodes), though ``step`` traces (a callback).
"""

from __future__ import annotations

import warnings
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.envs.worlds import WorldParams, space_of
from cpjax.types import Array, PRNGKey

__all__ = ["GymnasiumState", "GymnasiumWorld", "forkable"]

# Gymnasium tasks whose observation is that of cpjax's MJX task (positions without x, velocities clipped to
# +-10), with the same action box and health bounds: that task's victims act there as they are and its
# divergences read the same quantities; the physics is Gymnasium's XML, not Brax's
SAME_AS_MJX = {f"gymnasium:{task}-v{v}": env for task, env in (("Hopper", "hopper"), ("Walker2d", "walker2d"))
               for v in (4, 5)}
DEFAULT_MAX_STEPS = 10_000  # where Gymnasium registers no max_episode_steps (ALE)
_LEN = 8  # bytes of the length prefix of a snapshot


@flax.struct.dataclass
class GymnasiumState:
    """One moment of a Gymnasium env: its snapshot, the observation it was reached with, steps since reset."""

    snapshot: Array  # [capacity] uint8: length prefix, the serialised state, zero padding
    obs: Array  # [obs_dim] float32
    t: Array  # int32


# ------------------------------------------------------------------------------------ what is saved
def _rng_bytes(env) -> bytes:
    """``env.np_random``'s PCG64 state as 40 bytes (two 128-bit ints, ``has_uint32``, ``uinteger``)."""
    s = env.np_random.bit_generator.state
    if s["bit_generator"] != "PCG64":
        raise ValueError(f"env.np_random is a {s['bit_generator']} generator; cpjax restores PCG64 only")
    words = [s["state"]["state"], s["state"]["inc"]]
    return b"".join(w.to_bytes(16, "little") for w in words) + np.array(
        [s["has_uint32"], s["uinteger"]], np.uint32).tobytes()


def _set_rng(env, b: bytes) -> None:
    state, inc = int.from_bytes(b[:16], "little"), int.from_bytes(b[16:32], "little")
    has, uint = np.frombuffer(b[32:40], np.uint32)
    env.np_random.bit_generator.state = {"bit_generator": "PCG64", "state": {"state": state, "inc": inc},
                                         "has_uint32": int(has), "uinteger": int(uint)}


class _Mujoco:
    """MuJoCo's integration state, then ``xpos`` and ``xipos`` (float64)."""

    def __init__(self, env):
        import mujoco

        self.mj, self.spec = mujoco, mujoco.mjtState.mjSTATE_INTEGRATION
        self.n = mujoco.mj_stateSize(env.model, self.spec)

    def save(self, env) -> bytes:
        state = np.empty(self.n, np.float64)
        self.mj.mj_getState(env.model, env.data, state, self.spec)
        return state.tobytes() + env.data.xpos.tobytes() + env.data.xipos.tobytes()

    def load(self, env, b: bytes) -> None:
        d, k, nb = env.data, 8 * self.n, env.data.xpos.size * 8
        self.mj.mj_setState(env.model, d, np.frombuffer(b[:k], np.float64), self.spec)
        d.xpos[:] = np.frombuffer(b[k:k + nb], np.float64).reshape(d.xpos.shape)
        d.xipos[:] = np.frombuffer(b[k + nb:k + 2 * nb], np.float64).reshape(d.xipos.shape)


class _Classic:
    """``env.state`` in its dtype of the moment (Acrobot and MountainCar change it from reset to step) and,
    where the env has it, ``steps_beyond_terminated`` (-1: None)."""

    DTYPES = (np.float64, np.float32)

    def __init__(self, env):
        self.shape = np.shape(env.state)
        self.beyond = hasattr(env, "steps_beyond_terminated")

    def save(self, env) -> bytes:
        state = np.asarray(env.state)
        if state.dtype not in self.DTYPES or state.shape != self.shape:
            raise RuntimeError(f"{type(env).__name__}.state is {state.dtype}{list(state.shape)}; cpjax saves "
                               f"float64 or float32 {list(self.shape)}")
        code = self.DTYPES.index(state.dtype)
        raw = np.zeros(8 * state.size, np.uint8)
        raw[:state.nbytes] = np.frombuffer(state.tobytes(), np.uint8)
        extra = b""
        if self.beyond:
            b = env.steps_beyond_terminated
            extra = np.int64(-1 if b is None else b).tobytes()
        return bytes([code]) + raw.tobytes() + extra

    def load(self, env, b: bytes) -> None:
        dtype, size = np.dtype(self.DTYPES[b[0]]), int(np.prod(self.shape))
        env.state = np.frombuffer(b[1:1 + dtype.itemsize * size], dtype).reshape(self.shape).copy()
        if self.beyond:
            k = 1 + 8 * size
            s = int(np.frombuffer(b[k:k + 8], np.int64)[0])
            env.steps_beyond_terminated = None if s < 0 else s


class _Ale:
    """ale-py's ``cloneState(include_rng=True)``, serialised (its size varies a little with the game state)."""

    def __init__(self, env):
        import ale_py

        self.ale_py = ale_py

    def save(self, env) -> bytes:
        return env.ale.cloneState(include_rng=True).serialize()

    def load(self, env, b: bytes) -> None:
        env.ale.restoreState(self.ale_py.ALEState(b))


def forkable(env) -> type | None:
    """The snapshot kind that restores ``env`` (a Gymnasium env, unwrapped) exactly, or ``None``."""
    try:
        from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
    except ImportError:  # gymnasium without its MuJoCo extra
        MujocoEnv = ()  # noqa: N806
    if MujocoEnv and isinstance(env, MujocoEnv):
        return _Mujoco
    if type(env).__module__.startswith("gymnasium.envs.classic_control") and hasattr(env, "state"):
        return _Classic
    if type(env).__module__.startswith("ale_py") and hasattr(env, "ale"):
        return _Ale
    return None


def registered() -> tuple[str, ...]:
    """Every env id Gymnasium registers (ALE's too, where ale-py is installed)."""
    import gymnasium

    try:
        import ale_py

        gymnasium.register_envs(ale_py)
    except ImportError:
        pass
    return tuple(gymnasium.registry)


def _traced(*xs) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in xs)


# ------------------------------------------------------------------------------------ the world
class GymnasiumWorld:
    """A registered Gymnasium env as a cpjax ``Env`` whose states are exact forks.

    Args:
      env_id: a Gymnasium id (``Hopper-v4``, ``CartPole-v1``, ``ALE/Pong-v5``).
      **kwargs: to ``gymnasium.make``.
    Raises:
      ValueError: an env whose state cpjax cannot restore exactly, one with extra registered wrappers
        or a non-box observation, or an action box with per-dimension bounds (one line each).
    """

    jittable = False  # episodes run in the host loop (cpjax.attacks.host_episode)

    def __init__(self, env_id: str, **kwargs: Any):
        import gymnasium

        registered()
        self.name = f"gymnasium:{env_id}"
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # v4's "out of date" notices
                made = gymnasium.make(env_id, **kwargs)
        except (ImportError, gymnasium.error.DependencyNotInstalled) as e:
            raise ValueError(f"{self.name} needs a package Gymnasium did not find ({str(e).splitlines()[0]}): "
                             "pip install 'cpjax[gymnasium]'") from None
        if made.spec is not None and made.spec.additional_wrappers:
            names = ", ".join(w.name for w in made.spec.additional_wrappers)
            raise ValueError(f"{self.name}: registered with wrappers ({names}) whose state cpjax does not restore")
        self.gym_env, self.unwrapped = made, made.unwrapped
        self.unwrapped.reset(seed=0)  # some envs have their state only from the first reset on
        kind = forkable(self.unwrapped)
        if kind is None:
            raise ValueError(f"{self.name}: cpjax cannot save and restore a {type(self.unwrapped).__name__}'s state "
                             "exactly, so it cannot fork it; allowed: Gymnasium's MuJoCo tasks, classic control "
                             "(CartPole, Pendulum, Acrobot, MountainCar) and ALE games")
        box = made.observation_space
        if not isinstance(box, gymnasium.spaces.Box):
            raise ValueError(f"{self.name}: observation space {box}; cpjax takes a Box (flattened to float32)")
        self.action_space = space_of(made.action_space, self.name)
        self._act_dtype = made.action_space.dtype
        self.obs_dim = int(np.prod(box.shape))
        low, high = (np.ravel(np.asarray(b, np.float32)) for b in (box.low, box.high))
        if np.all(np.isfinite(low)) and np.all(np.isfinite(high)):
            self.obs_low, self.obs_high = low, high  # a perturbation stays inside it
        self.max_steps = int(made.spec.max_episode_steps or DEFAULT_MAX_STEPS) if made.spec else DEFAULT_MAX_STEPS
        self._kind = kind(self.unwrapped)
        first = len(self._payload())
        # headroom where the size varies (ALE); a fixed-size snapshot needs none
        self.capacity = _LEN + first + (4096 if kind is _Ale else 0)
        self._reset_fn = jax.jit(self._reset)
        self._step_fn = jax.jit(self._step)

    def __repr__(self) -> str:
        return f"GymnasiumWorld({self.name!r}, obs_dim={self.obs_dim}, action_space={self.action_space!r})"

    @property
    def default_params(self) -> WorldParams:
        return WorldParams(env=None, max_steps=self.max_steps)

    # -------------------------------------------------------------------------------- the host side
    def _payload(self) -> bytes:
        return self._kind.save(self.unwrapped) + _rng_bytes(self.unwrapped)

    def _snapshot(self) -> np.ndarray:
        payload = self._payload()
        if _LEN + len(payload) > self.capacity:
            raise RuntimeError(f"{self.name}: a snapshot of {len(payload)} bytes, more than the {self.capacity - _LEN} "
                               "this env was sized for")
        out = np.zeros(self.capacity, np.uint8)
        out[:_LEN] = np.frombuffer(np.int64(len(payload)).tobytes(), np.uint8)
        out[_LEN:_LEN + len(payload)] = np.frombuffer(payload, np.uint8)
        return out

    def restore(self, snapshot: np.ndarray) -> None:
        """Put the Gymnasium env at ``snapshot`` (``GymnasiumState.snapshot``)."""
        snapshot = np.asarray(snapshot, np.uint8)
        n = int(np.frombuffer(snapshot[:_LEN].tobytes(), np.int64)[0])
        payload = snapshot[_LEN:_LEN + n].tobytes()
        self._kind.load(self.unwrapped, payload[:-40])
        _set_rng(self.unwrapped, payload[-40:])

    def _obs(self, obs) -> np.ndarray:
        return np.ravel(np.asarray(obs)).astype(np.float32)

    def _host_reset(self, seed: np.ndarray):
        seed = np.asarray(seed)
        lead = seed.shape
        snaps, obs = [], []
        for s in seed.reshape(-1):
            o, _ = self.unwrapped.reset(seed=int(s))
            snaps.append(self._snapshot())
            obs.append(self._obs(o))
        return (np.reshape(np.stack(snaps), lead + (self.capacity,)),
                np.reshape(np.stack(obs), lead + (self.obs_dim,)))

    def _host_step(self, snapshot: np.ndarray, action: np.ndarray):
        snapshot, action = np.asarray(snapshot), np.asarray(action)  # (a callback may hand over jax arrays)
        lead = snapshot.shape[:-1]
        snaps = snapshot.reshape((-1, self.capacity))
        acts = action.reshape((snaps.shape[0],) + tuple(self.action_space.shape))
        out = {k: [] for k in ("snapshot", "obs", "reward", "terminated", "truncated")}
        for snap, a in zip(snaps, acts):
            self.restore(snap)
            a = int(a) if self.action_space.discrete else np.asarray(a, self._act_dtype)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # stepping a fork past its end is what a look-ahead does
                o, r, term, trunc, _ = self.unwrapped.step(a)
            for k, v in (("snapshot", self._snapshot()), ("obs", self._obs(o)), ("reward", np.float32(r)),
                         ("terminated", np.bool_(term)), ("truncated", np.bool_(trunc))):
                out[k].append(v)
        return tuple(np.reshape(np.stack(v), lead + np.shape(v[0])) for v in out.values())

    # -------------------------------------------------------------------------------- the JAX side
    def _reset(self, key: PRNGKey) -> tuple[Array, Array]:
        seed = jax.random.randint(key, (), 0, 2**31 - 1)
        shapes = (jax.ShapeDtypeStruct((self.capacity,), jnp.uint8), jax.ShapeDtypeStruct((self.obs_dim,), jnp.float32))
        return jax.pure_callback(self._host_reset, shapes, seed, vmap_method="broadcast_all")

    def _step(self, snapshot: Array, action: Array):
        if self.action_space.discrete:
            action = jnp.asarray(action, jnp.int32)
        else:
            action = self.action_space.clip(jnp.asarray(action, jnp.float32))
        shapes = (jax.ShapeDtypeStruct((self.capacity,), jnp.uint8), jax.ShapeDtypeStruct((self.obs_dim,), jnp.float32),
                  jax.ShapeDtypeStruct((), jnp.float32), jax.ShapeDtypeStruct((), jnp.bool_),
                  jax.ShapeDtypeStruct((), jnp.bool_))
        return jax.pure_callback(self._host_step, shapes, snapshot, action, vmap_method="broadcast_all")

    def reset(self, key: PRNGKey, params: WorldParams) -> tuple[Array, GymnasiumState]:
        """``env.reset(seed=randint(key, 0, 2**31 - 1))``: obs ``[obs_dim]`` and the state (``t = 0``)."""
        del params
        snapshot, obs = self._reset_fn(key)
        return obs, GymnasiumState(snapshot=snapshot, obs=obs, t=np.int32(0))

    def step(self, key: PRNGKey, state: GymnasiumState, action: Array, params: WorldParams):
        """Restore ``state``, then Gymnasium's ``step``: obs, state, reward, done and info with ``crashed``
        (``terminated``), ``truncated`` and ``t``.  ``key`` is unused (the env's RNG is in the state)."""
        del key
        if _traced(state.snapshot, action, state.t, params.max_steps):
            snapshot, obs, reward, terminated, lib_truncated = self._step_fn(state.snapshot, action)
        else:  # the host loop's own call: no callback (it costs more than the step)
            if not self.action_space.discrete:
                action = np.clip(np.asarray(action, np.float32), self.action_space.low, self.action_space.high)
            snapshot, obs, reward, terminated, lib_truncated = self._host_step(np.asarray(state.snapshot), np.asarray(action))
        t = state.t + 1
        truncated = (lib_truncated | (t >= params.max_steps)) & ~terminated
        info = {"crashed": terminated, "truncated": truncated, "t": t}
        return obs, GymnasiumState(snapshot=snapshot, obs=obs, t=t), reward, terminated | truncated, info

    def observe(self, state: GymnasiumState, params: WorldParams) -> Array:
        del params
        return state.obs
