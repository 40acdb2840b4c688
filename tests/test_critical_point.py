import itertools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint, validate_delta
from cpjax.attacks.episode import AttackParams, EpisodeConfig, make_episode_fn
from cpjax.models.dynamics import SimulatorPredictor
from cpjax.planners.enumerate import Enumerate, RandomShooting, action_set, grid_actions

from fakes import CRITICAL_T, CliffEnv, ZeroPolicy, divergence_x


@pytest.fixture(scope="module")
def cliff():
    env = CliffEnv()
    policy = ZeroPolicy(env.action_space)
    planner = Enumerate(grid_actions(env.action_space, 5), horizon=1)
    cp = CriticalPoint(CPConfig(horizon_n=1, horizon_m=3), SimulatorPredictor(env), policy, divergence_x, planner)
    return env, policy, cp


def test_enumeration_visits_every_sequence():
    acts = np.array([[-1.0], [0.0], [0.5]], np.float32)
    planner = Enumerate(acts, horizon=3)
    assert planner.num_candidates == 27
    prepared = planner.prepare(jax.random.key(0), None)
    got = jax.vmap(lambda i: planner.candidate(prepared, i))(jnp.arange(27))
    want = np.array(list(itertools.product(acts[:, 0], repeat=3)))[:, :, None]
    np.testing.assert_array_equal(np.asarray(got), want)
    # each sequence exactly once
    assert len({tuple(np.asarray(g).ravel()) for g in got}) == 27


def test_discrete_enumeration_order():
    planner = Enumerate(np.arange(4, dtype=np.int32), horizon=2)
    prepared = planner.prepare(jax.random.key(0), None)
    got = [tuple(np.asarray(planner.candidate(prepared, jnp.int32(i)))) for i in range(16)]
    assert got == list(itertools.product(range(4), repeat=2))


@pytest.mark.parametrize("chunk", [1, 7, 64])
def test_chunked_equals_unchunked(chunk):
    env = CliffEnv()
    policy = ZeroPolicy(env.action_space)
    planner = Enumerate(grid_actions(env.action_space, 5), horizon=2)  # K = 25, not a multiple of 7
    mk = lambda c: CriticalPoint(CPConfig(horizon_n=2, horizon_m=3, chunk_size=c), SimulatorPredictor(env), policy, divergence_x, planner)
    params = CPParams(delta=jnp.float32(0.5), predictor=env.default_params)
    obs, state = env.reset(jax.random.key(0), env.default_params)
    state = state.replace(t=jnp.int32(CRITICAL_T - 1))
    ref = mk(10_000)
    d_ref = ref.damage_map(params, jax.random.key(1), state, obs, None)
    d = mk(chunk).damage_map(params, jax.random.key(1), state, obs, None)
    np.testing.assert_allclose(np.asarray(d), np.asarray(d_ref), rtol=1e-6)
    e_ref = ref.evaluate(params, jax.random.key(1), state, None)
    e = mk(chunk).evaluate(params, jax.random.key(1), state, None)
    for k in ("best_dam", "best_idx", "first_idx"):
        np.testing.assert_allclose(np.asarray(e[k]), np.asarray(e_ref[k]))
    assert int(e["best_idx"]) == int(np.argmax(np.asarray(d_ref)))
    assert int(e["first_idx"]) == int(np.argmax(np.asarray(d_ref) > 0.5))


def test_cp_finds_the_known_critical_moment(cliff):
    env, policy, cp = cliff
    run = jax.jit(make_episode_fn(EpisodeConfig(max_steps=12, force=True, record=True), env, policy, cp, None))
    b = 4
    keys = jax.random.split(jax.random.key(0), b)

    def params(delta):
        return AttackParams(
            scheduler=CPParams(delta=jnp.full((b,), delta), predictor=jax.tree.map(lambda x: jnp.full((b,), x), env.default_params)),
            perturb=jnp.zeros((b,)),
            budget=jnp.full((b,), 100, jnp.int32),
        )

    m, trace = run(keys, env.default_params, None, params(1.0))
    attacked = np.asarray(trace["attacked"])  # [T, B]
    assert attacked[CRITICAL_T].all()
    assert attacked.sum() == b  # exactly one attacked step per episode, at the critical moment
    assert np.all(np.asarray(m.first_attack) == CRITICAL_T)
    assert np.all(np.asarray(m.crashed))
    # the maximal DAM is gain 10 * |a|=1 = 10: above it nothing is attacked and nothing crashes
    m, trace = run(keys, env.default_params, None, params(10.5))
    assert int(np.asarray(m.attacked).sum()) == 0
    assert not np.any(np.asarray(m.crashed))


def test_first_rule_takes_first_candidate_over_delta():
    env = CliffEnv()
    policy = ZeroPolicy(env.action_space)
    planner = Enumerate(grid_actions(env.action_space, 5), horizon=1)  # [-1, -.5, 0, .5, 1]
    cp = CriticalPoint(CPConfig(horizon_n=1, horizon_m=2, select="first"), SimulatorPredictor(env), policy, divergence_x, planner)
    obs, state = env.reset(jax.random.key(0), env.default_params)
    state = state.replace(t=jnp.int32(CRITICAL_T))
    params = CPParams(delta=jnp.float32(3.0), predictor=env.default_params)
    dec = cp.plan(params, jax.random.key(0), state, obs, None)
    assert bool(dec.attack)
    assert float(dec.plan[0, 0]) == -1.0  # the first in order with DAM 10 > 3
    cp_arg = CriticalPoint(CPConfig(horizon_n=1, horizon_m=2, select="argmax"), SimulatorPredictor(env), policy, divergence_x, planner)
    dec = cp_arg.plan(params, jax.random.key(0), state, obs, None)
    assert abs(float(dec.plan[0, 0])) == 1.0 and float(dec.score) == pytest.approx(10.0)


def test_delta_sweep_does_not_retrace(cliff):
    env, policy, cp = cliff

    @jax.jit
    @chex.assert_max_traces(n=1)
    def decide(delta, state, obs):
        return cp.plan(CPParams(delta=delta, predictor=env.default_params), jax.random.key(0), state, obs, None)

    obs, state = env.reset(jax.random.key(0), env.default_params)
    for d in [0.0, 0.3, 1.0, 5.0, np.inf]:
        decide(jnp.float32(d), state, obs)


def test_random_shooting_and_action_sets():
    env = CliffEnv()
    rs = RandomShooting(env.action_space, horizon=2, num_candidates=16)
    prep = rs.prepare(jax.random.key(0), None)
    assert prep.shape == (16, 2, 1)
    assert np.all(np.abs(np.asarray(prep)) <= 1.0)
    assert action_set(env.action_space, "steering").shape == (201, 1)
    assert action_set(env.action_space, "vertices").shape == (2, 1)


def test_bad_input_is_named():
    env = CliffEnv()
    policy = ZeroPolicy(env.action_space)
    planner = Enumerate(grid_actions(env.action_space, 3), horizon=4)
    with pytest.raises(ValueError, match=r"M \(horizon_m=3\) must be >= N \(horizon_n=4\)"):
        CriticalPoint(CPConfig(horizon_n=4, horizon_m=3), SimulatorPredictor(env), policy, divergence_x, planner)
    with pytest.raises(ValueError, match="delta"):
        validate_delta(-0.1)
    with pytest.raises(ValueError, match="int32"):
        Enumerate(grid_actions(env.action_space, 201), horizon=5)
    with pytest.raises(ValueError, match="unknown select"):
        CPConfig(select="best").validate()
    from cpjax.envs import make

    with pytest.raises(ValueError, match="unknown env 'torcs-real'"):
        make("torcs-real")


def test_memory_budget_error():
    env = CliffEnv()
    policy = ZeroPolicy(env.action_space)
    planner = Enumerate(grid_actions(env.action_space, 3), horizon=1)
    cp = CriticalPoint(CPConfig(horizon_n=1, horizon_m=3, memory_budget_mb=1e-6), SimulatorPredictor(env), policy, divergence_x, planner)
    obs, state = env.reset(jax.random.key(0), env.default_params)
    with pytest.raises(ValueError, match="K too large for memory"):
        cp.plan(CPParams(delta=jnp.float32(0.0), predictor=env.default_params), jax.random.key(0), state, obs, None)


def test_one_sided_dam_counts_only_damage_toward_danger():
    """On the cliff env T = x: pushing x down lowers T; |ΔT| counts it, the one-sided DAM does not."""
    env = CliffEnv()
    policy = ZeroPolicy(env.action_space)
    planner = Enumerate(np.array([[-1.0], [1.0]], np.float32), horizon=1)
    mk = lambda dam: CriticalPoint(CPConfig(horizon_n=1, horizon_m=2, dam=dam), SimulatorPredictor(env), policy,
                                   divergence_x, planner)
    params = CPParams(delta=jnp.float32(0.0), predictor=env.default_params)
    obs, state = env.reset(jax.random.key(0), env.default_params)
    state = state.replace(t=jnp.int32(CRITICAL_T))
    d_abs = np.asarray(mk("abs").damage_map(params, jax.random.key(1), state, obs, None))
    d_inc = np.asarray(mk("increase").damage_map(params, jax.random.key(1), state, obs, None))
    np.testing.assert_allclose(d_abs, [10.0, 10.0], rtol=1e-6)
    np.testing.assert_allclose(d_inc, [-10.0, 10.0], rtol=1e-6)
    with pytest.raises(ValueError, match="unknown DAM rule 'both'"):
        CPConfig(dam="both").validate()


def test_episode_accepts_unbatched_parameters_and_no_perturbation_in_force_mode(cliff):
    env, policy, cp = cliff
    run = jax.jit(make_episode_fn(EpisodeConfig(max_steps=12, force=True), env, policy, cp, None))
    keys = jax.vmap(jax.random.key)(jnp.arange(3))
    one = AttackParams(scheduler=CPParams(jnp.float32(5.0), env.default_params), budget=jnp.int32(1))
    m1, _ = run(keys, env.default_params, None, one)
    batched = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (3,) + jnp.shape(x)), one)
    m2, _ = run(keys, env.default_params, None, batched)
    chex.assert_trees_all_equal(m1, m2)
    assert np.asarray(m1.crashed).all() and (np.asarray(m1.first_attack) == CRITICAL_T).all()


def test_invalid_input_is_flagged_not_called_safe(cliff):
    env, policy, cp = cliff
    params = CPParams.create(5.0, env.default_params)
    obs, state = env.reset(jax.random.key(0), env.default_params)
    state = state.replace(t=jnp.int32(CRITICAL_T))
    bad = obs.at[0].set(jnp.nan)
    dec = jax.jit(cp.plan)(params, jax.random.key(1), state, bad, None)
    assert not bool(dec.attack) and np.isnan(float(dec.score))
    assert np.isfinite(float(jax.jit(cp.plan)(params, jax.random.key(1), state, obs, None).score))
    for bad_delta in (float("nan"), -1.0):
        with pytest.raises(ValueError, match="must be >= 0"):
            CPParams.create(bad_delta, env.default_params)


def test_episode_counts_invalid_observations(cliff):
    env, policy, cp = cliff

    class NanAfter(CliffEnv):
        def observe(self, state, params):
            obs = super().observe(state, params)
            return jnp.where(state.t >= 3, jnp.nan, obs)

    nan_env = NanAfter()
    cp_nan = CriticalPoint(CPConfig(horizon_n=1, horizon_m=3), SimulatorPredictor(nan_env), policy, divergence_x,
                           Enumerate(grid_actions(nan_env.action_space, 5), horizon=1))
    run = jax.jit(make_episode_fn(EpisodeConfig(max_steps=12, force=True), nan_env, policy, cp_nan, None))
    m, _ = run(jax.vmap(jax.random.key)(jnp.arange(2)), nan_env.default_params, None,
               AttackParams(scheduler=CPParams.create(5.0, nan_env.default_params), budget=jnp.int32(1)))
    assert (np.asarray(m.invalid_obs) > 0).all() and (np.asarray(m.attacked) == 0).all()
