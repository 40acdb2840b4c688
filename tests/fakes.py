"""Tiny hand-made environments and policies whose critical moments are known in advance."""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from cpjax.types import BoxSpace, DiscreteSpace

CRITICAL_T = 5


@flax.struct.dataclass
class CliffState:
    x: jax.Array
    t: jax.Array


@flax.struct.dataclass
class CliffParams:
    gain_critical: float = 10.0
    gain_other: float = 0.1
    max_steps: int = 12


class CliffEnv:
    """x' = x + gain(t) * a; the action matters (gain 10) only at t = CRITICAL_T.

    obs = [x, t]; reward = 1 - |x|; the episode ends when |x| > 2 (a crash) or at max_steps.
    A policy that does nothing keeps x = 0; one forced action at t = 5 crashes it.
    """

    name = "cliff"
    obs_dim = 2

    def __init__(self, discrete: bool = False):
        self.action_space = DiscreteSpace(3) if discrete else BoxSpace(act_dim=1)

    @property
    def default_params(self):
        return CliffParams()

    def _a(self, action):
        if isinstance(self.action_space, DiscreteSpace):
            return (action.astype(jnp.float32) - 1.0)
        return action[0]

    def observe(self, state, params):
        return jnp.stack([state.x, state.t.astype(jnp.float32)])

    def reset(self, key, params):
        s = CliffState(x=jnp.float32(0.0) * jax.random.uniform(key), t=jnp.int32(0))
        return self.observe(s, params), s

    def step(self, key, state, action, params):
        gain = jnp.where(state.t == CRITICAL_T, params.gain_critical, params.gain_other)
        s = CliffState(x=state.x + gain * self._a(action), t=state.t + 1)
        crashed = jnp.abs(s.x) > 2.0
        truncated = s.t >= params.max_steps
        done = crashed | truncated
        reward = 1.0 - jnp.abs(s.x)
        return self.observe(s, params), s, reward, done, {"crashed": crashed, "truncated": truncated & ~crashed}


class ZeroPolicy:
    """Always outputs 0 (continuous) or the 'do nothing' action 1 (discrete)."""

    def __init__(self, space):
        self.action_space = space

    def output(self, params, obs):
        if isinstance(self.action_space, DiscreteSpace):
            return jnp.array([0.0, 5.0, 0.0]) + 0.0 * obs[0]
        return jnp.zeros((1,)) + 0.0 * obs[0]

    def act(self, params, obs):
        y = self.output(params, obs)
        if isinstance(self.action_space, DiscreteSpace):
            return jnp.argmax(y).astype(jnp.int32)
        return y


def divergence_x(obs):
    return obs[0]



def cli_fails(capsys, argv, match):
    """``cpjax.cli.main(argv)`` exits with code 2 and one line on stderr (no traceback) naming ``match``."""
    import pytest

    from cpjax.cli import main

    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert match in err, err
    return err


@flax.struct.dataclass
class SeededCliffState:
    x: jax.Array
    t: jax.Array
    t_crit: jax.Array


class SeededCliffEnv(CliffEnv):
    """The cliff drawn from the reset key: ``x_0 ~ U[0, 0.5)`` and the critical step ``t_c ~ U{3..8}``.

    obs = [x, t, t_c]: each seed's episode shows its own start and its own critical step, so a run
    on the wrong seeds shows in its returns (which fingerprint ``x_0``) and in its crashes.
    """

    name = "seeded_cliff"
    obs_dim = 3

    def observe(self, state, params):
        return jnp.stack([state.x, state.t.astype(jnp.float32), state.t_crit.astype(jnp.float32)])

    def reset(self, key, params):
        kx, kt = jax.random.split(key)
        s = SeededCliffState(x=0.5 * jax.random.uniform(kx), t=jnp.int32(0),
                             t_crit=jax.random.randint(kt, (), 3, 9, jnp.int32))
        return self.observe(s, params), s

    def step(self, key, state, action, params):
        gain = jnp.where(state.t == state.t_crit, params.gain_critical, params.gain_other)
        s = state.replace(x=state.x + gain * self._a(action), t=state.t + 1)
        crashed = jnp.abs(s.x) > 2.0
        truncated = s.t >= params.max_steps
        reward = 1.0 - jnp.abs(s.x)
        return self.observe(s, params), s, reward, crashed | truncated, {"crashed": crashed,
                                                                        "truncated": truncated & ~crashed}


class AtStep:
    """A scheduler that forces the action +1 at step ``params["t"]`` (the knob: when)."""

    horizon = 1

    def decide(self, params, key, env_state, obs, t, victim_params):
        from cpjax.types import AttackDecision

        return AttackDecision(attack=t == params["t"], plan=jnp.ones((1, 1)), score=jnp.float32(0.0))


def make_seeded_cliff():
    """``--env tests.fakes:make_seeded_cliff``: the seeded cliff as a world for the CLI's verbs."""
    return SeededCliffEnv()


def make_zero_victim(env):
    """``--victim tests.fakes:make_zero_victim``: the do-nothing policy, no parameters."""
    return ZeroPolicy(env.action_space), {"unused": jnp.zeros(())}
