"""Native-MuJoCo copies of the brax tasks (the CPU training path) against the MJX env they stand for."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from cpjax.agents.normalization import init_running_stats
from cpjax.agents.ppo.host import HostPPOState, NumpyActorCritic, export_host_policy, host_evaluate, train_host
from cpjax.agents.ppo.networks import make_ppo_networks
from cpjax.agents.ppo.train import PPOConfig
from cpjax.envs.mujoco import MujocoEnv
from cpjax.envs.mujoco_host import HostMujoco


@pytest.fixture(scope="module")
def mjx_envs():
    return {n: MujocoEnv(n) for n in ("hopper", "walker2d", "halfcheetah")}


@pytest.mark.parametrize("name", ["hopper", "walker2d", "halfcheetah"])
def test_host_steps_like_mjx(mjx_envs, name):
    """From the MJX env's reset state, 10 random actions give the same observations and rewards
    (float64 MuJoCo vs float32 MJX: they agree to ~1e-4 at first and drift apart slowly, as two
    precisions of a contact-rich simulation do) and the same terminations."""
    env = mjx_envs[name]
    p = env.default_params
    host = HostMujoco(name, 1, mjx_env=env)
    obs, st = env.reset(jax.random.key(3), p)
    d = host.data[0]
    d.qpos[:] = np.asarray(st.brax_state.pipeline_state.q, np.float64)
    d.qvel[:] = np.asarray(st.brax_state.pipeline_state.qd, np.float64)
    mujoco.mj_forward(host.model, d)
    np.testing.assert_allclose(host._observe(d), np.asarray(obs), atol=1e-6)
    step = jax.jit(env.step)
    rng = np.random.default_rng(0)
    for _ in range(10):
        a = rng.uniform(-1, 1, env.action_space.act_dim).astype(np.float32)
        o, st, r, done, info = step(jax.random.key(0), st, jnp.asarray(a), p)
        _, hr, hterm, _, hfinal = host.step(a[None])
        np.testing.assert_allclose(hfinal[0], np.asarray(o), atol=1e-2, rtol=1e-2)
        np.testing.assert_allclose(hr[0], float(r), atol=1e-2, rtol=1e-2)
        assert bool(hterm[0]) == bool(info["crashed"])
        if bool(done):
            break


def test_host_resets_and_truncates(mjx_envs):
    host = HostMujoco("halfcheetah", 2, seed=0, max_steps=5, mjx_env=mjx_envs["halfcheetah"])
    obs0 = host.reset()
    assert obs0.shape == (2, host.obs_dim) and not np.allclose(obs0[0], obs0[1])  # reset noise per copy
    for t in range(5):
        obs, r, term, trunc, final = host.step(np.zeros((2, host.act_dim)))
    assert trunc.all() and not term.any()  # the cheetah never terminates; step 5 truncates
    assert host.t.tolist() == [0, 0] and not np.allclose(obs, final)  # reset after the last step
    with pytest.raises(ValueError, match="no host MuJoCo version of 'inverted_pendulum'"):
        HostMujoco("inverted_pendulum", 1)


@pytest.mark.parametrize("activation", ["relu", "tanh"])
def test_numpy_forward_equals_flax(mjx_envs, activation):
    env = mjx_envs["hopper"]
    nets = make_ppo_networks(env.action_space, (32, 16), (24, 8), activation, init_log_std=-1.5)
    params = {"actor": nets.actor.init(jax.random.key(0), jnp.zeros(env.obs_dim)),
              "critic": nets.critic.init(jax.random.key(1), jnp.zeros(env.obs_dim))}
    obs = np.random.default_rng(0).normal(size=(5, env.obs_dim)).astype(np.float32)
    fwd = NumpyActorCritic(params, activation)
    mean, value = fwd(obs)
    dist = nets.actor.apply(params["actor"], obs)
    np.testing.assert_allclose(mean, np.asarray(dist.mean), atol=1e-5)
    np.testing.assert_allclose(value, np.asarray(nets.critic.apply(params["critic"], obs)), atol=1e-5)
    raw = mean + 0.3
    np.testing.assert_allclose(fwd.log_prob(raw, mean), np.asarray(dist.log_prob(jnp.asarray(raw))), atol=1e-4)


def test_train_host_runs_exports_and_resumes(mjx_envs, tmp_path):
    """A few iterations run, the exported policy is the MJX env's victim (same actions as the numpy
    forward on normalised observations), the same seed gives the same parameters, and a resumed run
    continues from the saved iteration."""
    env = mjx_envs["hopper"]
    cfg = PPOConfig(num_envs=2, rollout_len=32, epochs=2, minibatches=4, normalize_obs=True, total_steps=64 * 3,
                    actor_hidden=(16,), critic_hidden=(16,), init_log_std=-1.0)
    tr, st, hist = train_host(cfg, "hopper", progress=False, mjx_env=env)
    assert int(st.iteration) == 3 and len(hist) == 3 and float(st.obs_stats.count) == 64 * 3
    _, st2, _ = train_host(cfg, "hopper", progress=False, mjx_env=env)
    jax.tree.map(np.testing.assert_array_equal, st.params, st2.params)
    policy, params = export_host_policy(tr, st)
    obs = np.random.default_rng(1).normal(size=(3, env.obs_dim)).astype(np.float32)
    fwd = NumpyActorCritic(st.params, cfg.activation)
    norm = (obs - np.asarray(st.obs_stats.mean)) / np.asarray(st.obs_stats.std)
    np.testing.assert_allclose(np.asarray(jax.vmap(lambda o: policy.act(params, o))(obs)),
                               np.tanh(fwd(norm)[0]), atol=1e-5)
    ev = host_evaluate(cfg, env, st, episodes=3, seed=10_000)
    # after 192 steps of training hopper cannot hop yet: every episode ends by the health check,
    # long before the time limit, and the evaluation is a function of its seed
    assert ev["fell"] == 3 and 0 < ev["length_mean"] < 0.5 * cfg.eval_steps, ev
    assert host_evaluate(cfg, env, st, episodes=3, seed=10_000) == ev
    assert host_evaluate(cfg, env, st, episodes=3, seed=10_001)["return_mean"] != ev["return_mean"]
    ckpt = tmp_path / "state"
    train_host(cfg, "hopper", progress=False, mjx_env=env, checkpoint_path=ckpt)
    longer = PPOConfig(**{**cfg.__dict__, "total_steps": 64 * 5})
    _, st3, hist3 = train_host(longer, "hopper", progress=False, mjx_env=env, checkpoint_path=ckpt, resume=True)
    assert int(st3.iteration) == 5 and len(hist3) == 2
    assert isinstance(st3, HostPPOState) and st3.ret_stats.mean.shape == init_running_stats(1).mean.shape


class _LinearPolicy:
    """``a = tanh(W obs)``: a cheap deterministic victim for the predictor tests."""

    def __init__(self, space):
        self.action_space = space

    def output(self, params, obs):
        return jnp.tanh(params @ obs)

    def act(self, params, obs):
        return self.output(params, obs)


def _host_fork(env, st):
    """A native copy set to the MJX state (positions and velocities rounded to float32, as the predictor's are)."""
    host = HostMujoco(env.name, 1, mjx_env=env)
    d = host.data[0]
    d.qpos[:] = np.asarray(st.brax_state.pipeline_state.q, np.float32)
    d.qvel[:] = np.asarray(st.brax_state.pipeline_state.qd, np.float32)
    mujoco.mj_forward(host.model, d)
    return host


def test_native_predictor_forks_like_the_host_copy_and_cp_scores_them(mjx_envs):
    """``--predictor native``: jitted and vmapped forks step as ``HostMujoco`` steps from the MJX
    state, and CP's DAM over the hopper's 8 vertices equals a brute-force enumeration on host copies."""
    from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint
    from cpjax.divergences import hopper_fall
    from cpjax.models.native import NativeMujocoPredictor
    from cpjax.planners.enumerate import Enumerate, grid_actions
    from cpjax.protocol.sweep import SweepConfig

    env = mjx_envs["hopper"]
    p = env.default_params
    obs, st = env.reset(jax.random.key(3), p)
    pred = NativeMujocoPredictor(env)
    z0 = pred.init(p, st, obs)
    np.testing.assert_allclose(np.asarray(pred.observe(p, z0)), np.asarray(obs))
    acts = np.random.default_rng(0).uniform(-1, 1, (4, 3, env.action_space.act_dim)).astype(np.float32)

    def roll(a):
        def body(z, ai):
            z = pred.step(p, z, ai)
            return z, pred.observe(p, z)

        return jax.lax.scan(body, z0, a)[1]

    got = np.asarray(jax.jit(jax.vmap(roll))(jnp.asarray(acts)))
    for k in range(4):
        host = _host_fork(env, st)
        for t in range(3):
            final = host.step(acts[k, t][None])[4]
            np.testing.assert_allclose(got[k, t], final[0], atol=1e-4)

    policy = _LinearPolicy(env.action_space)
    w = jnp.asarray(np.random.default_rng(1).normal(0, 0.3, (env.action_space.act_dim, env.obs_dim)), jnp.float32)
    verts = grid_actions(env.action_space, 2)
    cp = CriticalPoint(CPConfig(horizon_n=1, horizon_m=3), pred, policy, hopper_fall, Enumerate(verts, 1))
    dec = jax.jit(cp.plan)(CPParams(delta=jnp.float32(0.0), predictor=p), jax.random.key(0), st, obs, w)

    def t_after(first):
        host = _host_fork(env, st)
        o = np.asarray(obs)
        for t in range(3):
            a = np.asarray(first) if (t == 0 and first is not None) else np.asarray(policy.act(w, jnp.asarray(o)))
            o = host.step(a[None])[4][0]
        return float(hopper_fall(jnp.asarray(o)))

    base = t_after(None)
    dams = np.array([abs(t_after(v) - base) for v in np.asarray(verts)])
    assert float(dec.score) == pytest.approx(dams.max(), abs=1e-3)
    np.testing.assert_allclose(np.asarray(dec.plan[0]), np.asarray(verts)[np.argmax(dams)])
    with pytest.raises(ValueError, match="native"):
        SweepConfig(env="driving", predictor="native")
