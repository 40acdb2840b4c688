"""Toy envs and the pure env wrappers (auto-reset, episode statistics, time limit, vmap)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.envs.toy import Chain, Pendulum, PointMass
from cpjax.envs.wrappers import AutoReset, EpisodeStats, TimeLimit, VecEnv
from cpjax.types import Env



@pytest.fixture(scope="module", autouse=True)
def _check_key_reuse():
    """Keys are split, never reused: checked for this module only (not a global switch)."""
    with jax.debug_key_reuse(True):
        yield

ENVS = [PointMass(), Chain(), Pendulum("swingup"), Pendulum("balance")]


def constant_action(env, value):
    space = env.action_space
    if space.discrete:
        return jnp.asarray(value, jnp.int32)
    return jnp.full(space.shape, value, jnp.float32)


def run(env, params, action, steps, key):
    """``steps`` steps under a constant action in one jitted scan.

    Returns a list over steps of ``(obs, state, reward, done, info)`` (host values).
    """

    @jax.jit
    def go(key):
        k_reset, k_run = jax.random.split(key)
        _, state = env.reset(k_reset, params)

        def body(state, k):
            obs, state, r, d, info = env.step(k, state, action, params)
            return state, (obs, state, r, d, info)

        return jax.lax.scan(body, state, jax.random.split(k_run, steps))[1]

    obs, states, r, d, info = jax.device_get(go(key))
    pick = lambda tree, t: jax.tree_util.tree_map(lambda x: x[t], tree)  # noqa: E731
    return [(obs[t], pick(states, t), float(r[t]), bool(d[t]), pick(info, t)) for t in range(steps)]


# -------------------------------------------------------------------------------------- toy envs
@pytest.mark.parametrize("env", ENVS, ids=lambda e: e.name)
def test_toy_env_protocol_and_shapes(env):
    assert isinstance(env, Env)
    params = env.default_params
    obs, state = jax.jit(env.reset)(jax.random.key(0), params)
    assert obs.shape == (env.obs_dim,)
    np.testing.assert_allclose(env.observe(state, params), obs)
    a = env.action_space.sample(jax.random.key(1))
    obs2, state2, r, d, info = jax.jit(env.step)(jax.random.key(2), state, a, params)
    assert obs2.shape == (env.obs_dim,) and r.shape == () and d.shape == () and d.dtype == bool
    assert set(info) == {"truncated"}
    hash(env)  # usable as a jit static


@pytest.mark.parametrize("env", [PointMass(), Pendulum("swingup")], ids=lambda e: e.name)
def test_continuous_toy_envs_are_differentiable(env):
    params = env.default_params
    _, state = env.reset(jax.random.key(0), params)
    a = jnp.full(env.action_space.shape, 0.3)

    def f(a):
        obs, _, r, _, _ = env.step(jax.random.key(1), state, a, params)
        return r + obs.sum()

    g = jax.jit(jax.grad(f))(a)
    eps = 1e-3
    f = jax.jit(f)
    fd = (f(a + eps) - f(a - eps)) / (2 * eps)
    np.testing.assert_allclose(g.sum(), fd, rtol=1e-2, atol=1e-4)
    assert float(jnp.abs(g).sum()) > 0


def test_chain_optimal_return_and_termination():
    env = Chain(n=8)
    out = run(env, env.default_params, jnp.int32(1), 7, jax.random.key(0))
    rewards = [o[2] for o in out]
    assert [o[3] for o in out] == [False] * 6 + [True]
    assert not out[-1][4]["truncated"]
    np.testing.assert_allclose(sum(rewards), 1.0 - 0.01 * 6, atol=1e-6)


def test_point_mass_truncates_at_time_limit():
    env = PointMass()
    out = run(env, env.default_params, jnp.zeros(1), 50, jax.random.key(0))
    assert [o[3] for o in out] == [False] * 49 + [True]
    assert out[-1][4]["truncated"] and not out[-2][4]["truncated"]


def test_pendulum_swingup_matches_gym_formula():
    env = Pendulum("swingup")
    p = env.default_params
    _, state = env.reset(jax.random.key(0), p)
    th, thd, u = float(state.th), float(state.th_dot), 1.5
    _, new, r, _, _ = env.step(jax.random.key(1), state, jnp.array([u]), p)
    thd_new = np.clip(thd + (3 * 10 / 2 * np.sin(th) + 3.0 * u) * 0.05, -8, 8)
    norm_th = ((th + np.pi) % (2 * np.pi)) - np.pi
    np.testing.assert_allclose(float(new.th_dot), thd_new, rtol=1e-5)
    np.testing.assert_allclose(float(new.th), th + thd_new * 0.05, rtol=1e-5)
    np.testing.assert_allclose(float(r), -(norm_th**2 + 0.1 * thd**2 + 0.001 * u**2), rtol=1e-5)


def test_pendulum_balance_falls_without_control():
    env = Pendulum("balance")
    out = run(env, env.default_params, jnp.zeros(1), 60, jax.random.key(3))
    first_done = [o[3] for o in out].index(True)
    assert first_done < 40 and not out[first_done][4]["truncated"]


# ------------------------------------------------------------------------------------- wrappers
def test_auto_reset_on_termination():
    env = AutoReset(Chain(n=4))
    out = run(env, env.default_params, jnp.int32(1), 7, jax.random.key(0))
    dones = [o[3] for o in out]
    assert dones == [False, False, True, False, False, True, False]
    obs, _, r, _, info = out[2]
    np.testing.assert_array_equal(obs, jax.nn.one_hot(0, 4))  # fresh episode
    np.testing.assert_array_equal(info["final_obs"], jax.nn.one_hot(3, 4))  # the goal it reached
    assert info["terminated"] and not info["truncated"] and r == 1.0
    np.testing.assert_array_equal(out[3][0], jax.nn.one_hot(1, 4))  # the new episode goes on
    assert set(info) == {"truncated", "terminated", "final_obs"}


def test_auto_reset_on_truncation_keeps_final_obs():
    env = AutoReset(Chain(n=8))  # always left: never reaches the goal, times out at 24
    out = run(env, env.default_params, jnp.int32(0), 25, jax.random.key(0))
    assert [o[3] for o in out].count(True) == 1 and out[23][3]
    info = out[23][4]
    assert info["truncated"] and not info["terminated"]
    assert int(out[23][1].t) == 0 and int(out[24][1].t) == 1  # the state was reset


def test_time_limit_truncates_and_keeps_real_terminations():
    short = TimeLimit(Chain(n=8), max_steps=5)
    out = run(short, short.default_params, jnp.int32(1), 5, jax.random.key(0))
    assert [o[3] for o in out] == [False] * 4 + [True]
    assert out[-1][4]["truncated"]
    long = TimeLimit(Chain(n=4), max_steps=3)  # terminates (goal) exactly at the time limit
    out = run(long, long.default_params, jnp.int32(1), 3, jax.random.key(0))
    assert out[-1][3] and not out[-1][4]["truncated"]
    with pytest.raises(ValueError, match="max_steps"):
        TimeLimit(Chain(), max_steps=0)


def test_episode_stats_counts_finished_episodes():
    env = EpisodeStats(AutoReset(Chain(n=4)))
    out = run(env, env.default_params, jnp.int32(1), 7, jax.random.key(0))
    s = out[-1][1]
    assert int(s.episodes) == 2 and int(s.last_length) == 3
    np.testing.assert_allclose(float(s.last_return), 1.0 - 0.02, atol=1e-6)
    np.testing.assert_allclose(float(s.episode_return), -0.01, atol=1e-6)  # 1 step into episode 3
    assert int(s.episode_length) == 1
    info = out[2][4]
    np.testing.assert_allclose(info["episode_return"], 0.98, atol=1e-6)
    assert info["episode_length"] == 3


def test_vec_env_matches_single_instances_and_stats_reference():
    """B vmapped envs under random actions agree with a per-env Python reference of the returns."""
    base = PointMass(obs_dim=2)
    env = EpisodeStats(AutoReset(TimeLimit(base, max_steps=7)))
    params = env.default_params
    B, T = 5, 30
    venv = VecEnv(env, B)
    k_reset, k_act, k_step = jax.random.split(jax.random.key(0), 3)
    k_reset_copy = jax.random.clone(k_reset)
    obs, state = venv.reset(k_reset, params)
    assert obs.shape == (B, 2) and state.episodes.shape == (B,)
    actions = jax.random.uniform(k_act, (T, B, 1), minval=-1, maxval=1)

    def body(carry, x):
        state, _ = carry
        a, k = x
        obs, state, r, d, info = venv.step(k, state, a, params)
        return (state, obs), (r, d, info["truncated"])

    (state, _), (rew, done, trunc) = jax.lax.scan(
        body, (state, obs), (actions, jax.random.split(k_step, T))
    )
    rew, done = np.asarray(rew), np.asarray(done)
    assert rew.shape == (T, B)
    # every 7 steps a truncation (PointMass's own limit is 50)
    assert done.sum(0).tolist() == [T // 7] * B and np.asarray(trunc).sum() == B * (T // 7)
    for b in range(B):
        rets, acc = [], 0.0
        for t in range(T):
            acc += rew[t, b]
            if done[t, b]:
                rets.append(acc)
                acc = 0.0
        np.testing.assert_allclose(float(state.last_return[b]), rets[-1], rtol=1e-5)
        np.testing.assert_allclose(float(state.episode_return[b]), acc, rtol=1e-5, atol=1e-6)
        assert int(state.episodes[b]) == len(rets)

    # batch element 0 is the single-instance env driven by the same keys
    keys = jax.random.split(k_reset_copy, B)
    o0, s0 = env.reset(keys[0], params)
    np.testing.assert_allclose(o0, obs[0])
