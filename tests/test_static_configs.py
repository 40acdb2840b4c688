"""Static configuration holders are frozen dataclasses: equal configurations are equal and hash
alike (one ``jit`` compilation between them), different ones never compare equal (no collision)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.agents.networks import MLP, NetworkPolicy
from cpjax.attacks.baselines import EveryStep, RandomTiming, StrategicallyTimed, Uniform
from cpjax.attacks.cw import CarliniWagner, CWConfig
from cpjax.attacks.fgsm import FGSM, FGSMConfig
from cpjax.attacks.pgd import PGD, PGDConfig
from cpjax.envs.driving import DrivingEnv
from cpjax.envs.tracks import TRACK_SPECS
from cpjax.models.dynamics import LearnedModel, SimulatorPredictor
from cpjax.planners.enumerate import Enumerate, RandomShooting
from cpjax.protocol.torcs_sweep import SteeringLevels
from cpjax.studies.torcs_sim2sim import PreFixTyres
from cpjax.types import BoxSpace, DiscreteSpace, StaticArray
from fakes import CliffEnv


def _same(a, b) -> bool:
    return a == b and hash(a) == hash(b)


def _traces_and_results(fn, statics):
    """Jit ``fn(static)`` with ``static`` as a static argument; the trace count and each result."""
    traces = []

    def body(static):
        traces.append(static)
        return fn(static)

    jitted = jax.jit(body, static_argnums=0)
    results = [np.asarray(jitted(s)) for s in statics]
    return len(traces), results, traces


def test_static_array_is_a_value():
    x = np.arange(6, dtype=np.float32).reshape(3, 2)
    a = StaticArray.of(x)
    assert _same(a, StaticArray.of(x.copy()))
    np.testing.assert_array_equal(a.array, x)
    assert not a.array.flags.writeable
    assert a != StaticArray.of(x.astype(np.float64))  # same values, another dtype
    assert a != StaticArray.of(x.reshape(2, 3))  # same bytes, another shape
    assert a != StaticArray.of(np.where(x == 0, -0.0, x))  # differs in one bit


def test_driving_env_compares_its_configuration():
    assert _same(DrivingEnv(), DrivingEnv(tracks=tuple(TRACK_SPECS), frame_skip=5.0))  # canonical form
    assert DrivingEnv() != DrivingEnv(discrete_actions=7)
    assert DrivingEnv() != DrivingEnv(frame_skip=1)
    assert DrivingEnv() != DrivingEnv(tracks=("oval",))
    assert PreFixTyres() != DrivingEnv() and _same(PreFixTyres(), PreFixTyres())  # the class counts
    assert DrivingEnv(discrete_actions=7).name == "driving-discrete"
    with pytest.raises(ValueError, match="unknown tracks"):
        DrivingEnv(tracks=("nurburgring",))
    with pytest.raises(dataclasses.FrozenInstanceError):
        DrivingEnv().frame_skip = 1


def test_equal_driving_envs_share_a_compilation_and_different_ones_do_not_collide():
    envs = [DrivingEnv(tracks=("oval",)), DrivingEnv(tracks=("oval",)), DrivingEnv(tracks=("technical",))]
    n, (a, b, c), traces = _traces_and_results(lambda env: env.track_length(jnp.int32(0)), envs)
    assert n == 2 and traces[1] is envs[2]  # the second oval env reused the first one's program
    assert a == b != c
    assert c == pytest.approx(float(envs[2].table.length[0]))


def test_planners_compare_by_value():
    grid = np.linspace(-1, 1, 5, dtype=np.float32)[:, None]
    assert _same(Enumerate(grid, 2), Enumerate(grid.copy(), horizon=2))
    assert Enumerate(grid, 2) != Enumerate(grid, 1)
    assert Enumerate(grid, 1) != Enumerate(grid[::-1], 1)
    np.testing.assert_array_equal(Enumerate(grid, 2).actions, grid)
    assert Enumerate(grid, 2).num_candidates == 25
    planners = [Enumerate(grid, 1), Enumerate(grid.copy(), 1), Enumerate(2 * grid, 1)]
    n, (a, b, c), _ = _traces_and_results(lambda p: p.prepare(None, None), planners)
    assert n == 2
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(c, 2 * grid)
    space = BoxSpace(act_dim=2)
    assert _same(RandomShooting(space, 1, 8), RandomShooting(space, 1.0, 8))
    assert RandomShooting(space, 1, 8) != RandomShooting(space, 1, 9)


def test_predictors_and_policies_compare_by_value_or_by_env_identity():
    space = BoxSpace(act_dim=1)
    assert _same(LearnedModel(3, space, [16, 16]), LearnedModel(3, space, (16, 16)))
    assert LearnedModel(3, space, (16,)) != LearnedModel(3, space, (32,))
    assert _same(SimulatorPredictor(DrivingEnv()), SimulatorPredictor(DrivingEnv()))  # a value env
    cliff = CliffEnv()
    assert _same(SimulatorPredictor(cliff), SimulatorPredictor(cliff))
    assert SimulatorPredictor(cliff) != SimulatorPredictor(CliffEnv())  # an identity env: never mixed
    mlp = MLP((8,), 2)
    assert _same(NetworkPolicy(mlp, DiscreteSpace(2)), NetworkPolicy(MLP((8,), 2), DiscreteSpace(2)))
    assert NetworkPolicy(mlp, DiscreteSpace(2)) != NetworkPolicy(MLP((8,), 2, "relu"), DiscreteSpace(2))
    model = LearnedModel(3, space)
    assert _same(SteeringLevels(model, np.array([-1.0, 0.0, 1.0])), SteeringLevels(model, (-1, 0, 1)))
    assert SteeringLevels(model, (-1.0, 1.0)) != SteeringLevels(model, (-1.0, 0.5))


def test_baselines_compare_class_and_configuration():
    disc = NetworkPolicy(MLP((8,), 3), DiscreteSpace(3))
    cont = NetworkPolicy(MLP((8,), 1), BoxSpace(act_dim=1))
    assert _same(Uniform(cont), Uniform(cont, target="opposite"))  # the default rule, resolved
    assert Uniform(cont) != Uniform(cont, target="random")
    assert Uniform(cont) != Uniform(cont, horizon=2)
    assert Uniform(cont) != RandomTiming(cont) and RandomTiming(cont) != EveryStep(cont)
    assert _same(StrategicallyTimed(disc), StrategicallyTimed(disc, temperature=1))
    assert StrategicallyTimed(disc) != StrategicallyTimed(disc, temperature=2.0)
    assert StrategicallyTimed(disc).horizon == 1
    with pytest.raises(ValueError, match="discrete action spaces only"):
        StrategicallyTimed(cont)


def test_perturbations_are_frozen_values_sharing_one_compilation():
    cont = NetworkPolicy(MLP((8,), 2), BoxSpace(act_dim=2))
    disc = NetworkPolicy(MLP((8,), 3), DiscreteSpace(3))
    assert _same(CarliniWagner(cont), CarliniWagner(NetworkPolicy(MLP((8,), 2), BoxSpace(act_dim=2)), CWConfig()))
    assert CarliniWagner(cont) != CarliniWagner(cont, CWConfig(steps=3))
    assert CarliniWagner(cont) != CarliniWagner(disc)
    assert _same(FGSM(cont), FGSM(cont, FGSMConfig(targeted=False)))
    assert FGSM(cont) != FGSM(cont, FGSMConfig(targeted=True))
    assert FGSM(cont) != CarliniWagner(cont)  # the class counts
    assert _same(PGD(cont), PGD(cont, PGDConfig()))
    assert PGD(cont) != PGD(cont, PGDConfig(steps=3))
    assert repr(CarliniWagner(cont)).startswith("CarliniWagner(policy=")
    for attack in (CarliniWagner(cont), FGSM(cont), PGD(cont)):
        with pytest.raises(dataclasses.FrozenInstanceError):
            attack.cfg = None
    with pytest.raises(TypeError, match="action_space"):
        FGSM(object())

    params = cont.init(jax.random.PRNGKey(0), 4)
    obs, target = jnp.linspace(-1.0, 1.0, 4), jnp.array([0.5, -0.5])
    attacks = [
        CarliniWagner(cont, CWConfig(steps=2, search_steps=1)),
        CarliniWagner(NetworkPolicy(MLP((8,), 2), BoxSpace(act_dim=2)), CWConfig(steps=2, search_steps=1)),
        CarliniWagner(cont, CWConfig(steps=3, search_steps=1)),
        FGSM(cont),
        FGSM(cont, FGSMConfig()),
    ]
    n, results, traces = _traces_and_results(lambda a: a(params, obs, target).adv_obs, attacks)
    assert n == 3 and traces[1] is attacks[2] and traces[2] is attacks[3]  # equal ones reused a program
    np.testing.assert_array_equal(results[0], results[1])
    np.testing.assert_array_equal(results[3], results[4])
