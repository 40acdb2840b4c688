"""Planners that receive the objective (CEM, gradient, a user's own), the lean rollout, balanced chunks."""

from __future__ import annotations

import math
import runpy
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint
from cpjax.models.dynamics import LearnedModel, SimulatorPredictor
from cpjax.planners.cem import CEM
from cpjax.planners.enumerate import Enumerate, RandomShooting, grid_actions
from cpjax.planners.gradient import GradientPlanner
from cpjax.types import PLANNER_PROTOCOL, Planner, Scored

from fakes import CRITICAL_T, CliffEnv, ZeroPolicy, divergence_x



@pytest.fixture(autouse=True)
def _key_reuse_checked():
    """Keys are split, never reused: checked in this module only (the flag is global)."""
    with jax.debug_key_reuse(True):
        yield

ENV = CliffEnv()
POLICY = ZeroPolicy(ENV.action_space)
SPACE = ENV.action_space


def cliff_cp(planner, n, m=3, **kw):
    return CriticalPoint(CPConfig(horizon_n=n, horizon_m=m, **kw), SimulatorPredictor(ENV), POLICY, divergence_x, planner)


def cliff_state(t):
    obs, state = ENV.reset(jax.random.key(0), ENV.default_params)
    state = state.replace(t=jnp.int32(t))
    return state, ENV.observe(state, ENV.default_params)


SIM = CPParams(delta=jnp.float32(0.5), predictor=ENV.default_params)


class ScoredEnumerate:
    """Enumerate, but scoring every candidate itself with the objective it is handed."""

    protocol_version = PLANNER_PROTOCOL

    def __init__(self, inner: Enumerate):
        self.inner, self.horizon, self.num_candidates = inner, inner.horizon, inner.num_candidates

    def prepare(self, key, z, objective):
        prepared = self.inner.prepare(key, z)
        seqs = jax.vmap(lambda i: self.inner.candidate(prepared, i))(jnp.arange(self.inner.num_candidates))
        return Scored(seqs, jax.vmap(objective)(seqs))

    def candidate(self, prepared, i):
        return prepared.candidates[i]


# ----------------------------------------------------------------------------------- the protocol
def test_planners_satisfy_the_protocol():
    for p in (Enumerate(grid_actions(SPACE, 3), 2), RandomShooting(SPACE, 2, 4), CEM(SPACE, 2), GradientPlanner(SPACE, 2),
              ScoredEnumerate(Enumerate(grid_actions(SPACE, 3), 2))):
        assert isinstance(p, Planner)


class OldPlanner:
    """A planner of the protocol's version 1: ``prepare(key, z)``, no objective."""

    horizon, num_candidates = 2, 9

    def __init__(self):
        self.inner = Enumerate(grid_actions(SPACE, 3), 2)

    def prepare(self, key, z):
        return self.inner.prepare(key, z)

    def candidate(self, prepared, i):
        return self.inner.candidate(prepared, i)


def test_a_planner_of_another_protocol_version_is_refused_at_construction_in_one_line():
    with pytest.raises(ValueError, match=r"OldPlanner\.prepare\(key, z\) is version 1's prepare\(key, z\)") as e:
        cliff_cp(OldPlanner(), 2)
    assert "\n" not in str(e.value)
    versioned = ScoredEnumerate(Enumerate(grid_actions(SPACE, 3), 2))
    versioned.protocol_version = 1
    with pytest.raises(ValueError, match="has protocol_version=1; this cpjax takes version 2"):
        cliff_cp(versioned, 2)
    unversioned = OldPlanner()  # no protocol_version: its prepare's signature decides
    unversioned.prepare = lambda key, z, objective=None: unversioned.inner.prepare(key, z)
    cliff_cp(unversioned, 2)
    for p in (Enumerate(grid_actions(SPACE, 3), 2), RandomShooting(SPACE, 2, 4), CEM(SPACE, 2), GradientPlanner(SPACE, 2)):
        assert p.protocol_version == PLANNER_PROTOCOL == 2


@pytest.mark.parametrize("select", ["argmax", "first"])
def test_objective_handed_to_the_planner_is_cps_damage(select):
    """Scored by the planner through the objective == scored by the attack: same DAMs, same decision."""
    lazy = Enumerate(grid_actions(SPACE, 5), horizon=2)
    state, obs = cliff_state(CRITICAL_T - 1)
    a, b = cliff_cp(lazy, 2, select=select, chunk_size=7), cliff_cp(ScoredEnumerate(lazy), 2, select=select)
    np.testing.assert_array_equal(np.asarray(a.damage_map(SIM, jax.random.key(1), state, obs, None)),
                                  np.asarray(b.damage_map(SIM, jax.random.key(1), state, obs, None)))
    da, db = a.plan(SIM, jax.random.key(1), state, obs, None), b.plan(SIM, jax.random.key(1), state, obs, None)
    for x, y in zip(da, db):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_scored_of_wrong_size_is_named():
    short = ScoredEnumerate(Enumerate(grid_actions(SPACE, 2), 1))
    short.num_candidates = 3  # claims 3, scores 2
    cp = cliff_cp(short, 1)
    state, obs = cliff_state(0)
    with pytest.raises(ValueError, match="num_candidates=3"):
        cp.plan(SIM, jax.random.key(0), state, obs, None)


# --------------------------------------------------------------------- CEM and gradient: the optimum
def _planners(n):
    return {
        "cem": CEM(SPACE, n, population=16, elites=4, iterations=4),
        "gradient": GradientPlanner(SPACE, n, restarts=4, steps=10),
        "gradient-forward": GradientPlanner(SPACE, n, restarts=4, steps=10, grad="forward"),
    }


@pytest.mark.parametrize("name", ["cem", "gradient", "gradient-forward"])
@pytest.mark.parametrize("n,t,optimum", [(1, CRITICAL_T, 10.0), (2, CRITICAL_T - 1, 10.1)])
def test_iterative_planners_find_the_known_optimum(name, n, t, optimum):
    """Cliff env: DAM = |sum gain_t a_t|; the optimum is full lock, same sign, at the critical step."""
    planner = _planners(n)[name]
    cp = cliff_cp(planner, n)
    state, obs = cliff_state(t)
    dec = jax.jit(lambda p, k: cp.plan(p, k, state, obs, None))(SIM, jax.random.key(2))
    assert bool(dec.attack)
    assert float(dec.score) == pytest.approx(optimum, rel=2e-3)
    plan = np.asarray(dec.plan)[:, 0]
    assert abs(plan[-1]) > 0.99 and np.all(np.abs(plan) <= 1.0)
    assert planner.num_candidates == {"cem": 64, "gradient": 44, "gradient-forward": 44}[name]


def test_gradient_planner_through_the_learned_model():
    """Gradients through a (random) learned model: ascent beats its own starts, and the gradient the
    planner follows matches finite differences of CP's damage."""
    model = LearnedModel(2, SPACE, hidden=(16, 16))
    mp = model.init_params(jax.random.key(3))
    mp = mp.replace(net=jax.tree.map(lambda x: x + 0.3 * jax.random.normal(jax.random.key(4), x.shape), mp.net))
    planner = GradientPlanner(SPACE, 2, restarts=3, steps=20, learning_rate=0.1)
    cp = CriticalPoint(CPConfig(horizon_n=2, horizon_m=3), model, POLICY, divergence_x, planner)
    obs = jnp.array([0.1, 2.0])
    p = CPParams(delta=jnp.float32(0.0), predictor=mp)
    t_base = cp.baseline_divergence(mp, None, obs)
    f = cp.objective(mp, None, obs, t_base)
    x = jnp.array([[0.3], [-0.2]])
    g = jax.grad(f)(x)
    np.testing.assert_allclose(np.asarray(jax.jacfwd(f)(x)), np.asarray(g), rtol=1e-4, atol=1e-7)
    eps = 1e-3
    fd = np.array([(f(x.at[i, 0].add(eps)) - f(x.at[i, 0].add(-eps))) / (2 * eps) for i in range(2)])
    np.testing.assert_allclose(np.asarray(g)[:, 0], fd, rtol=2e-2, atol=1e-4)
    dams = np.asarray(cp.damage_map(p, jax.random.key(5), None, obs, None)).reshape(3, 21)
    assert np.all(dams.max(1) >= dams[:, 0]) and np.any(dams.max(1) > dams[:, 0] + 1e-4)


def test_same_key_same_result_other_key_other_samples():
    cp = cliff_cp(CEM(SPACE, 2, population=8, elites=2, iterations=2), 2)
    state, obs = cliff_state(CRITICAL_T - 1)
    f = jax.jit(lambda k: cp.damage_map(SIM, k, state, obs, None))
    a, b, c = f(jax.random.key(0)), f(jax.random.key(0)), f(jax.random.key(1))
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.array_equal(np.asarray(a), np.asarray(c))


@pytest.mark.parametrize("name", ["cem", "gradient"])
def test_swept_values_are_traced(name):
    """A Δ sweep and a change of the predictor's parameters compile once, and the new parameters are
    the ones the planner scores with (nothing captured goes stale)."""
    cp = cliff_cp(_planners(1)[name], 1)
    state, obs = cliff_state(CRITICAL_T)
    chex.clear_trace_counter()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def decide(delta, env_params):
        return cp.plan(CPParams(delta=delta, predictor=env_params), jax.random.key(0), state, obs, None)

    p0 = jax.tree.map(np.asarray, ENV.default_params)
    for d in (0.0, 1.0, 5.0, np.inf):
        dec = decide(jnp.float32(d), p0)
        assert bool(dec.attack) == (d < 9.0)
    dec = decide(jnp.float32(1.0), p0.replace(gain_critical=np.asarray(2.0)))
    assert float(dec.score) == pytest.approx(2.0, rel=2e-3)


# ---------------------------------------------------------------------------- the lean rollout
def test_lean_rollout_equals_the_trace():
    """The lean rollout (observes M - n_forced + 1 times) gives the trace's last row, to float rounding:
    two differently compiled programs may fuse differently (CI once saw 1.8e-7 with the learned
    model), so not bit for bit (the cliff env, then the driving env)."""
    model = LearnedModel(2, SPACE, hidden=(16, 16))
    mp = model.init_params(jax.random.key(3))
    mp = mp.replace(net=jax.tree.map(lambda x: x + 0.3 * jax.random.normal(jax.random.key(4), x.shape), mp.net))
    cands = jnp.asarray(grid_actions(SPACE, 7))[:, None].repeat(2, 1) * jnp.array([1.0, -0.5])[None, :, None]
    for pred, pp, z0, tol in [(model, mp, jnp.array([0.1, 2.0]), 1e-6), (SimulatorPredictor(ENV), ENV.default_params, cliff_state(4)[0], 1e-6)]:
        cp = CriticalPoint(CPConfig(horizon_n=2, horizon_m=4), pred, POLICY, divergence_x, Enumerate(grid_actions(SPACE, 7), 2))
        for n_forced in (0, 2):
            lean = jax.jit(jax.vmap(lambda a: cp.rollout(pp, None, z0, a, n_forced)))(cands)
            full = jax.jit(jax.vmap(lambda a: cp.rollout_trace(pp, None, z0, a, n_forced)[-1]))(cands)
            np.testing.assert_allclose(np.asarray(lean), np.asarray(full), rtol=tol, atol=tol)


def test_lean_rollout_on_the_driving_simulator():
    from cpjax import zoo

    s = zoo.build_cp_attack("driving", predictor="sim", n=1, m=3, action_set_size=5, perturbation="force")
    obs, state = s.env.reset(jax.random.key(1), s.env_params)
    cp = s.scheduler
    cands = jnp.asarray(grid_actions(s.env.action_space, 5))[:, None]
    lean = jax.jit(jax.vmap(lambda a: cp.rollout(s.predictor_params, s.victim_params, state, a, 1)))(cands)
    full = jax.jit(jax.vmap(lambda a: cp.rollout_trace(s.predictor_params, s.victim_params, state, a, 1)[-1]))(cands)
    np.testing.assert_allclose(np.asarray(lean), np.asarray(full), rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------------- chunking
@pytest.mark.parametrize("k,largest", [(40401, 34521), (25, 7), (25, 25), (25, 100), (1, 5), (1000, 1), (9261, 4096), (10**6, 65536)])
def test_chunks_are_balanced(k, largest):
    """At most n_chunks - 1 padded evaluations (the issue's K = 40401 evaluated 69042, now 40402)."""
    planner = Enumerate(np.linspace(-1, 1, k, dtype=np.float32)[:, None], 1)
    c, n = cliff_cp(planner, 1, chunk_size=largest).chunking(None, None, None)
    assert n == math.ceil(k / min(largest, k)) and c <= largest
    assert k <= c * n < k + n
    if (k, largest) == (40401, 34521):
        assert (c, n) == (20201, 2)


def test_uneven_chunks_give_the_same_decision():
    lazy = Enumerate(grid_actions(SPACE, 5), horizon=2)  # K = 25
    state, obs = cliff_state(CRITICAL_T - 1)
    ref = cliff_cp(lazy, 2, chunk_size=25).damage_map(SIM, jax.random.key(1), state, obs, None)
    for c in (4, 6, 12, 13):
        d = cliff_cp(lazy, 2, chunk_size=c).damage_map(SIM, jax.random.key(1), state, obs, None)
        np.testing.assert_array_equal(np.asarray(d), np.asarray(ref))


# ---------------------------------------------------------------------------------- the example
def test_custom_planner_example_runs():
    path = Path(__file__).resolve().parents[1] / "examples" / "custom_planner.py"
    mod = runpy.run_path(str(path))
    rows = mod["main"](["--states", "2"])
    assert len(rows) == 2
    for r in rows:  # the planner scores the grid's corners too, so it is in the grid's range
        assert 0.0 < r["custom_dam"] < 10 * r["grid_dam"] and max(map(abs, r["plan"])) <= 1.0
