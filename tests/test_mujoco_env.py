"""MuJoCo (brax/MJX) env adapter and the MuJoCo divergences.

Compilation dominates on CPU, so each jitted function is built once in a module-scoped fixture and
shared; almost everything runs on inverted_pendulum, with one (slow) hopper check.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax import divergences as dv
from cpjax.envs.mujoco import ENV_NAMES, MujocoEnv, MujocoParams, canonical_name, fork, take
from cpjax.types import Env

K = 4  # forked copies
M = 30  # rollout length: long enough for a constant push to topple the pole


def _leaves_equal(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return jax.tree.structure(a) == jax.tree.structure(b) and all(
        x.shape == y.shape and x.dtype == y.dtype and np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(la, lb)
    )


@pytest.fixture(scope="module")
def pend():
    """inverted_pendulum (built through its gym alias) and its jitted functions."""
    env = MujocoEnv("InvertedPendulum")
    params = env.default_params
    traces = {"step": 0}

    def step(key, state, action, params):
        traces["step"] += 1
        return env.step(key, state, action, params)

    def rollout(state, actions, params):
        """actions [M, 1] -> per-step (obs, reward, done, crashed, truncated) and the final state."""

        def body(s, a):
            obs, s, reward, done, info = env.step(jax.random.PRNGKey(0), s, a, params)
            return s, (obs, reward, done, info["crashed"], info["truncated"])

        return jax.lax.scan(body, state, actions)

    key = jax.random.PRNGKey(0)
    reset = jax.jit(env.reset)
    obs, state = reset(key, params)
    return dict(
        env=env,
        params=params,
        key=key,
        obs=obs,
        state=state,
        reset=reset,
        step=jax.jit(step),
        traces=traces,
        vrollout=jax.jit(jax.vmap(rollout, in_axes=(0, 0, None))),
    )


# ------------------------------------------------------------------------------------ names
def test_names_and_aliases():
    assert ENV_NAMES == ("inverted_pendulum", "hopper", "walker2d", "halfcheetah")
    for alias, name in [
        ("InvertedPendulum", "inverted_pendulum"),
        ("Hopper", "hopper"),
        ("HalfCheetah", "halfcheetah"),
        ("Walker2d", "walker2d"),
        ("Hopper-v4", "hopper"),
        ("half_cheetah", "halfcheetah"),
        ("walker2d", "walker2d"),
    ]:
        assert canonical_name(alias) == name


@pytest.mark.parametrize("bad", ["ant", "Humanoid", "", 3])
def test_unknown_env_name_raises(bad):
    with pytest.raises(ValueError, match="unknown MuJoCo env") as e:
        MujocoEnv(bad)
    assert repr(bad) in str(e.value) and "hopper" in str(e.value) and "'Walker2d'" in str(e.value)


# ---------------------------------------------------------------------------- reset / step
def test_protocol_and_spaces(pend):
    env = pend["env"]
    assert isinstance(env, Env)
    assert env.name == "inverted_pendulum" and env.obs_dim == 4
    assert env.action_space.act_dim == 1 and (env.action_space.low, env.action_space.high) == (-1, 1)
    assert env.obs_low.shape == env.obs_high.shape == (4,) and np.all(env.obs_low < env.obs_high)
    assert len(env.obs_names) == 4 and env.obs_names[1] == "pole_angle"
    assert isinstance(env.default_params, MujocoParams) and env.default_params.max_steps == 1000


def test_reset_shapes_and_matches_brax(pend):
    env, obs, state = pend["env"], pend["obs"], pend["state"]
    chex.assert_shape(obs, (4,))
    assert state.t.dtype == jnp.int32 and int(state.t) == 0
    np.testing.assert_array_equal(env.observe(state, pend["params"]), obs)
    # At the default noise scale the reset is brax's own, bit for bit.
    assert _leaves_equal(state.brax_state, jax.jit(env.brax_env.reset)(pend["key"]))
    # The noise scale is a traced parameter: zero noise gives the model's initial pose.
    obs0, _ = pend["reset"](pend["key"], pend["params"].replace(reset_noise_scale=0.0))
    np.testing.assert_array_equal(obs0, np.zeros(4))


def test_step_shapes_types_and_no_retrace(pend):
    env, params, state = pend["env"], pend["params"], pend["state"]
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    obs, s1, reward, done, info = pend["step"](keys[0], state, jnp.zeros(1), params)
    chex.assert_shape([obs, reward, done], [(4,), (), ()])
    assert reward.dtype == jnp.float32 and done.dtype == jnp.bool_
    assert set(info) >= {"crashed", "truncated", "t"} and int(s1.t) == 1
    assert float(reward) == 1.0 and not bool(done)
    np.testing.assert_array_equal(env.observe(s1, params), obs)
    # Its own output, a swept parameter and a new action do not retrace the jitted step.
    pend["step"](keys[1], s1, jnp.ones(1), params.replace(max_steps=7))
    pend["step"](keys[2], s1, -jnp.ones(1), params.replace(reset_noise_scale=0.5))
    assert pend["traces"]["step"] == 1


def test_truncation_at_max_steps(pend):
    params = pend["params"].replace(max_steps=2)
    keys = jax.random.split(jax.random.PRNGKey(2), 2)
    _, s1, _, d1, i1 = pend["step"](keys[0], pend["state"], jnp.zeros(1), params)
    _, _, _, d2, i2 = pend["step"](keys[1], s1, jnp.zeros(1), params)
    assert not bool(d1) and not bool(i1["truncated"])
    assert bool(d2) and bool(i2["truncated"]) and not bool(i2["crashed"])


# ----------------------------------------------------------------------------------- forking
def test_fork_copies_every_leaf(pend):
    state = pend["state"]
    states = fork(state, K)
    for leaf, forked in zip(jax.tree.leaves(state), jax.tree.leaves(states)):
        assert forked.shape == (K, *leaf.shape)
    for i in (0, K - 1):
        assert _leaves_equal(take(states, i), state)


def test_forks_with_same_actions_agree_and_different_actions_differ(pend):
    states = fork(pend["state"], K)
    same = jnp.broadcast_to(jnp.linspace(-0.3, 0.3, M)[:, None], (K, M, 1))
    final, (obs, *_) = pend["vrollout"](states, same, pend["params"])
    for i in range(1, K):
        assert _leaves_equal(take(final, i), take(final, 0))
        np.testing.assert_array_equal(obs[i], obs[0])

    different = same * jnp.linspace(-1.0, 1.0, K)[:, None, None]
    _, (obs, *_) = pend["vrollout"](states, different, pend["params"])
    first_step_gap = jnp.abs(obs[:, None, 0] - obs[None, :, 0]).max(-1)  # [K, K]
    assert bool(jnp.all(first_step_gap + jnp.eye(K) > 1e-6)), first_step_gap


def test_candidate_rerun_alone_equals_batched(pend):
    env, params = pend["env"], pend["params"]
    actions = jax.random.uniform(jax.random.PRNGKey(4), (K, M, 1), minval=-0.3, maxval=0.3)
    final, (obs, reward, done, _, _) = pend["vrollout"](fork(pend["state"], K), actions, params)
    i = 2
    state = pend["state"]
    for t, key in enumerate(jax.random.split(jax.random.PRNGKey(5), 8)):
        o, state, r, d, _ = pend["step"](key, state, actions[i, t], params)
        np.testing.assert_allclose(o, obs[i, t], atol=1e-5)
        assert float(r) == float(reward[i, t]) and bool(d) == bool(done[i, t])
    # (vmap and scan may let XLA reorder float ops, hence a tolerance rather than bit equality)
    np.testing.assert_allclose(env.observe(state, params), obs[i, 7], atol=1e-5)


def test_constant_push_topples_the_pendulum(pend):
    params = pend["params"]
    pushes = jnp.array([1.0, -1.0, 0.0, 0.0])[:, None, None] * jnp.ones((K, M, 1))
    _, (obs, _, done, crashed, truncated) = pend["vrollout"](fork(pend["state"], K), pushes, params)
    for i in (0, 1):  # pushed either way: the pole falls past 0.2 rad and the env says so
        assert bool(crashed[i].any()) and bool(done[i].any()) and not bool(truncated[i].any())
        first = int(jnp.argmax(crashed[i]))
        assert abs(float(obs[i, first, 1])) > 0.2 and abs(float(obs[i, first - 1, 1])) <= 0.2
        assert float(dv.pendulum_angle(obs[i, first])) > 0.2
    # the divergence tracks the fall: it grows along the pushed rollout's last steps
    t_series = dv.pendulum_angle(obs[0])
    assert float(t_series[int(jnp.argmax(crashed[0]))]) > float(t_series[0])


# -------------------------------------------------------------------------------------- hopper
@pytest.mark.slow
def test_hopper_reset_step_and_divergence():
    env = MujocoEnv("hopper")
    assert (env.obs_dim, env.action_space.act_dim) == (11, 3)
    assert np.all(env.obs_high[5:] == 10.0) and np.all(np.isinf(env.obs_high[:5]))
    params = env.default_params

    @jax.jit
    def reset_and_step(key):
        k_reset, k_step = jax.random.split(key)
        obs0, s0 = env.reset(k_reset, params)
        obs1, s1, reward, done, info = env.step(k_step, s0, jnp.zeros(3), params)
        return obs0, obs1, reward, done, info, s1

    obs0, obs1, reward, done, info, s1 = reset_and_step(jax.random.PRNGKey(0))
    chex.assert_shape([obs0, obs1], [(11,), (11,)])
    assert not bool(done) and not bool(info["crashed"]) and int(s1.t) == 1
    # obs[0] is the torso height brax's health check reads, obs[1] its pitch
    assert abs(float(obs0[0]) - 1.25) < 0.01 and abs(float(obs0[1])) < 0.01
    np.testing.assert_allclose(obs1[0], s1.pipeline_state.x.pos[0, 2], rtol=1e-6)
    np.testing.assert_allclose(obs1[1], s1.pipeline_state.q[2], rtol=1e-6)
    assert float(dv.hopper_fall(obs0)) < 0.1


# --------------------------------------------------------------------------------- divergences
def _obs(dim, **entries):
    obs = np.zeros(dim, np.float32)
    for i, v in entries.items():
        obs[int(i[1:])] = v
    return jnp.asarray(obs)


def test_hopper_divergence_orders_danger():
    T = dv.get_divergence("Hopper")
    heights = [1.3, 1.25, 1.1, 0.9, 0.71, 0.69]
    values = [float(T(_obs(11, i0=z))) for z in heights]
    assert values == sorted(values) and values[1] == 0.0
    assert values[-2] < 1.0 < values[-1]  # T crosses 1 where brax terminates (z = 0.7)
    pitches = [0.0, 0.05, -0.1, 0.19, -0.21]
    values = [float(T(_obs(11, i0=1.25, i1=a))) for a in pitches]
    assert values == sorted(values) and values[-2] < 1.0 < values[-1]
    # the binding constraint wins; the named parts score one cause each
    obs = _obs(11, i0=1.0, i1=0.15)
    assert float(T(obs)) == pytest.approx(max(0.25 / 0.55, 0.75))
    assert float(dv.get_divergence("hopper", "height")(obs)) == pytest.approx(0.25 / 0.55)
    assert float(dv.get_divergence("hopper", "pitch")(obs)) == pytest.approx(0.75)


def test_walker_divergence_orders_danger_and_hits_one_at_both_bounds():
    T = dv.get_divergence("walker2d")
    low = [float(T(_obs(17, i0=z))) for z in (1.25, 1.0, 0.85, 0.79)]
    assert low == sorted(low) and low[-2] < 1.0 < low[-1]
    assert float(T(_obs(17, i0=2.01))) > 1.0 > float(T(_obs(17, i0=1.9)))
    assert float(T(_obs(17, i0=1.25, i1=-1.01))) > 1.0 > float(T(_obs(17, i0=1.25, i1=0.9)))


def test_halfcheetah_and_pendulum_divergences():
    T = dv.get_divergence("HalfCheetah-v4")
    values = [float(T(_obs(17, i1=a))) for a in (0.0, 0.3, -0.8, np.pi / 2, 2.5, np.pi)]
    assert values == sorted(values) and values[3] == pytest.approx(1.0) and values[-1] == 2.0
    assert float(T(_obs(17, i1=2 * np.pi))) == pytest.approx(0.0, abs=1e-6)  # a full roll is level
    T = dv.get_divergence("inverted_pendulum")
    values = [float(T(_obs(4, i1=a, i0=1.0))) for a in (0.0, -0.05, 0.1, -0.3)]
    assert values == sorted(values) and values[-1] == pytest.approx(0.3)


def test_driving_divergence_and_batching():
    T = dv.get_divergence("driving")
    assert dv.get_divergence("driving-discrete") is T
    obs = jnp.array([[0.0, 0.1, 5.0], [0.0, -0.6, 5.0], [0.0, 1.2, 5.0]])
    np.testing.assert_allclose(jax.vmap(T)(obs), [0.1, 0.6, 1.2], rtol=1e-6)
    np.testing.assert_allclose(T(obs), [0.1, 0.6, 1.2], rtol=1e-6)  # works on [B, obs_dim] too
    assert jax.jit(T)(obs[0]).shape == ()


def test_get_divergence_errors():
    with pytest.raises(ValueError, match="no divergence for env 'ant'.*hopper.*driving"):
        dv.get_divergence("ant")
    with pytest.raises(ValueError, match="unknown divergence kind 'speed' for 'hopper'.*height"):
        dv.get_divergence("hopper", kind="speed")
    assert set(dv.DIVERGENCES) == {*ENV_NAMES, "driving", "pong", "breakout"}
