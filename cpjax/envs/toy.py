"""Tiny, fast, pure environments for tests and for checking learners and attacks.

All three satisfy ``cpjax.types.Env`` (gymnax style, one unbatched instance) and run thousands of
steps per millisecond on a CPU.  Each has its own time limit ``params.max_steps``: when it is
reached ``done`` is True and ``info["truncated"]`` is True (so learners bootstrap), while a real
termination sets ``done`` with ``info["truncated"]`` False.  Their ``step`` never resets; wrap them
in ``cpjax.envs.wrappers.AutoReset`` for training.

``PointMass``
  A 1-D double integrator pushed towards a random target.  obs ``[x - target, v]``, action a force
  in ``[-1, 1]``, reward ``-(x - target)^2 - 0.01 a^2``, 50 steps, never terminates.  A random policy
  scores about -35, a good bang-bang/PD controller about -5.

``Chain``
  A corridor of ``n`` cells (default 8), start in cell 0, goal in cell ``n-1``.  Two discrete
  actions: 0 = left, 1 = right.  obs one-hot ``[n]``.  Reward +1 on reaching the goal (terminates),
  -0.01 per step otherwise, 24 steps.  Optimal return ``1 - 0.01 (n-2)`` (0.94 for ``n = 8``); a
  uniform-random policy scores about -0.05.

``Pendulum``
  Gym's ``Pendulum-v1`` dynamics (torque in ``[-2, 2]``, obs ``[cos th, sin th, th_dot]``, th = 0
  upright).  ``task="swingup"``: start anywhere, reward ``-(th^2 + 0.1 th_dot^2 + 0.001 u^2)``,
  200 steps; random about -1200, solved about -150 to -200.  ``task="balance"``: start within 0.1 rad
  of upright, reward +1 per step, terminates when ``|th| > 0.5``; a random or zero policy falls
  within about 10-25 steps, the solvable maximum is 200 (a small CPU stand-in for MuJoCo's
  inverted pendulum).
"""

from __future__ import annotations

import dataclasses

import flax.struct
import jax
import jax.numpy as jnp

from cpjax.types import Array, BoxSpace, DiscreteSpace, PRNGKey

__all__ = [
    "PointMass",
    "PointMassParams",
    "PointMassState",
    "Chain",
    "ChainParams",
    "ChainState",
    "Pendulum",
    "PendulumParams",
    "PendulumState",
]


def _time_out(t: Array, max_steps: Array, terminated: Array) -> tuple[Array, Array]:
    """``(done, truncated)`` from the new step count ``t`` and the termination flag."""
    timeout = t >= max_steps
    return terminated | timeout, timeout & ~terminated


# ------------------------------------------------------------------------------------ point mass
@flax.struct.dataclass
class PointMassParams:
    dt: float = 0.1
    damping: float = 0.1
    target_range: float = 1.0
    max_steps: int = 50


@flax.struct.dataclass
class PointMassState:
    x: Array  # scalar position
    v: Array  # scalar velocity
    target: Array  # scalar target position
    t: Array  # int32 step count


@dataclasses.dataclass(frozen=True)
class PointMass:
    """1-D point mass (double integrator) to a random target; see the module docstring."""

    name: str = "point_mass"
    obs_dim: int = 2
    action_space: BoxSpace = BoxSpace(act_dim=1, low=-1.0, high=1.0)

    @property
    def default_params(self) -> PointMassParams:
        return PointMassParams()

    def reset(self, key: PRNGKey, params: PointMassParams) -> tuple[Array, PointMassState]:
        kx, kt = jax.random.split(key)
        r = params.target_range
        state = PointMassState(
            x=jax.random.uniform(kx, (), minval=-r, maxval=r),
            v=jnp.zeros(()),
            target=jax.random.uniform(kt, (), minval=-r, maxval=r),
            t=jnp.zeros((), jnp.int32),
        )
        return self.observe(state, params), state

    def step(
        self, key: PRNGKey, state: PointMassState, action: Array, params: PointMassParams
    ) -> tuple[Array, PointMassState, Array, Array, dict]:
        del key
        a = self.action_space.clip(action)[0]
        v = (1.0 - params.damping * params.dt) * state.v + params.dt * a
        x = state.x + params.dt * v
        t = state.t + 1
        new = PointMassState(x=x, v=v, target=state.target, t=t)
        reward = -((x - state.target) ** 2) - 0.01 * a**2
        done, truncated = _time_out(t, params.max_steps, jnp.bool_(False))
        return self.observe(new, params), new, reward, done, {"truncated": truncated}

    def observe(self, state: PointMassState, params: PointMassParams) -> Array:
        return jnp.stack([state.x - state.target, state.v])


# ----------------------------------------------------------------------------------------- chain
@flax.struct.dataclass
class ChainParams:
    step_cost: float = 0.01
    goal_reward: float = 1.0
    max_steps: int = 24


@flax.struct.dataclass
class ChainState:
    pos: Array  # int32 cell index
    t: Array  # int32 step count


@dataclasses.dataclass(frozen=True)
class Chain:
    """A corridor of ``n`` cells with the goal at the right end; see the module docstring."""

    n: int = 8
    name: str = "chain"

    def __post_init__(self):
        if self.n < 2:
            raise ValueError(f"Chain needs n >= 2 cells, got n={self.n}")

    @property
    def obs_dim(self) -> int:
        return self.n

    @property
    def action_space(self) -> DiscreteSpace:
        return DiscreteSpace(n=2)

    @property
    def default_params(self) -> ChainParams:
        return ChainParams()

    def reset(self, key: PRNGKey, params: ChainParams) -> tuple[Array, ChainState]:
        del key
        state = ChainState(pos=jnp.zeros((), jnp.int32), t=jnp.zeros((), jnp.int32))
        return self.observe(state, params), state

    def step(
        self, key: PRNGKey, state: ChainState, action: Array, params: ChainParams
    ) -> tuple[Array, ChainState, Array, Array, dict]:
        del key
        move = 2 * self.action_space.clip(action) - 1
        pos = jnp.clip(state.pos + move, 0, self.n - 1)
        t = state.t + 1
        at_goal = pos == self.n - 1
        new = ChainState(pos=pos, t=t)
        reward = jnp.where(at_goal, params.goal_reward, -params.step_cost)
        done, truncated = _time_out(t, params.max_steps, at_goal)
        return self.observe(new, params), new, reward, done, {"truncated": truncated}

    def observe(self, state: ChainState, params: ChainParams) -> Array:
        return jax.nn.one_hot(state.pos, self.n)


# -------------------------------------------------------------------------------------- pendulum
@flax.struct.dataclass
class PendulumParams:
    g: float = 10.0
    m: float = 1.0
    l: float = 1.0  # noqa: E741
    dt: float = 0.05
    max_speed: float = 8.0
    max_steps: int = 200
    balance_limit: float = 0.5  # |th| beyond which the balance task terminates
    balance_init: float = 0.1  # initial |th|, |th_dot| range of the balance task


@flax.struct.dataclass
class PendulumState:
    th: Array  # scalar angle, 0 = upright
    th_dot: Array  # scalar angular velocity
    t: Array  # int32 step count


def _angle_normalize(x: Array) -> Array:
    return ((x + jnp.pi) % (2 * jnp.pi)) - jnp.pi


@dataclasses.dataclass(frozen=True)
class Pendulum:
    """Gym ``Pendulum-v1`` swing-up, or a balance variant; see the module docstring."""

    task: str = "swingup"
    max_torque: float = 2.0
    obs_dim: int = 3

    def __post_init__(self):
        if self.task not in ("swingup", "balance"):
            raise ValueError(f"Pendulum task must be 'swingup' or 'balance', got {self.task!r}")

    @property
    def name(self) -> str:
        return f"pendulum_{self.task}"

    @property
    def action_space(self) -> BoxSpace:
        return BoxSpace(act_dim=1, low=-self.max_torque, high=self.max_torque)

    @property
    def default_params(self) -> PendulumParams:
        return PendulumParams()

    def reset(self, key: PRNGKey, params: PendulumParams) -> tuple[Array, PendulumState]:
        k1, k2 = jax.random.split(key)
        if self.task == "swingup":
            th = jax.random.uniform(k1, (), minval=-jnp.pi, maxval=jnp.pi)
            th_dot = jax.random.uniform(k2, (), minval=-1.0, maxval=1.0)
        else:
            b = params.balance_init
            th = jax.random.uniform(k1, (), minval=-b, maxval=b)
            th_dot = jax.random.uniform(k2, (), minval=-b, maxval=b)
        state = PendulumState(th=th, th_dot=th_dot, t=jnp.zeros((), jnp.int32))
        return self.observe(state, params), state

    def step(
        self, key: PRNGKey, state: PendulumState, action: Array, params: PendulumParams
    ) -> tuple[Array, PendulumState, Array, Array, dict]:
        del key
        u = self.action_space.clip(action)[0]
        th, th_dot = state.th, state.th_dot
        g, m, l, dt = params.g, params.m, params.l, params.dt  # noqa: E741
        th_dot_new = th_dot + (3 * g / (2 * l) * jnp.sin(th) + 3.0 / (m * l**2) * u) * dt
        th_dot_new = jnp.clip(th_dot_new, -params.max_speed, params.max_speed)
        th_new = th + th_dot_new * dt
        t = state.t + 1
        new = PendulumState(th=th_new, th_dot=th_dot_new, t=t)
        if self.task == "swingup":
            cost = _angle_normalize(th) ** 2 + 0.1 * th_dot**2 + 0.001 * u**2
            reward = -cost
            terminated = jnp.bool_(False)
        else:
            reward = jnp.ones(())
            terminated = jnp.abs(_angle_normalize(th_new)) > params.balance_limit
        done, truncated = _time_out(t, params.max_steps, terminated)
        return self.observe(new, params), new, reward, done, {"truncated": truncated}

    def observe(self, state: PendulumState, params: PendulumParams) -> Array:
        return jnp.stack([jnp.cos(state.th), jnp.sin(state.th), state.th_dot])
