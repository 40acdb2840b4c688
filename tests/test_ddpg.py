"""Replay buffer and the jitted DDPG/TD3 trainer on toy envs."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.agents.ddpg.train import (
    DDPGConfig,
    export_policy,
    load_checkpoint,
    make_train,
    save_checkpoint,
)
from cpjax.agents.networks import NetworkPolicy
from cpjax.agents.replay import replay_add, replay_init, replay_sample
from cpjax.checkpoint import CheckpointError
from cpjax.envs.toy import Chain, PointMass



@pytest.fixture(scope="module", autouse=True)
def _check_key_reuse():
    """Keys are split, never reused: checked for this module only (not a global switch)."""
    with jax.debug_key_reuse(True):
        yield


def trees_equal(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


# ---------------------------------------------------------------------------------- replay buffer
def test_replay_ring_buffer_overwrites_oldest_and_samples_valid():
    buf = replay_init({"x": jnp.zeros(()), "v": jnp.zeros(2)}, capacity=5)
    assert buf.capacity == 5 and int(buf.size) == 0
    add = jax.jit(replay_add)
    buf = add(buf, {"x": jnp.arange(3.0), "v": jnp.ones((3, 2))})
    assert int(buf.size) == 3 and int(buf.ptr) == 3
    buf = add(buf, {"x": jnp.arange(3.0, 6.0), "v": jnp.ones((3, 2))})  # wraps: 5 overwrites slot 0
    assert int(buf.size) == 5 and int(buf.ptr) == 1
    np.testing.assert_array_equal(buf.data["x"], [5.0, 1.0, 2.0, 3.0, 4.0])
    partial = add(replay_init({"x": jnp.zeros(())}, 10), {"x": jnp.arange(1.0, 4.0)})
    s = replay_sample(partial, jax.random.key(0), 1000)
    assert set(np.unique(np.asarray(s["x"]))) == {1.0, 2.0, 3.0}  # never the empty slots


# ----------------------------------------------------------------------------------- trainers
PM_CFG = DDPGConfig(
    num_envs=8, buffer_size=20_000, batch_size=128, learning_starts=500, updates_per_step=4,
    steps_per_call=50, actor_hidden=(64, 64), critic_hidden=(64, 64), gamma=0.95,
    eval_envs=32, eval_steps=50,
)


@pytest.fixture(scope="module")
def pm_run():
    """DDPG on PointMass: trainer, initial state, state after 16 calls (6400 transitions)."""
    tr = make_train(PM_CFG, PointMass())
    s0 = tr.init(jax.random.key(0))
    s = s0
    for _ in range(16):
        s, m = tr.update(s)
    return tr, s0, s


def evaluate(tr, state, seed=123):
    return float(tr.evaluate(state, jax.random.key(seed))["return_mean"])


def test_ddpg_learns_point_mass(pm_run):
    tr, s0, s = pm_run
    before, after = evaluate(tr, s0), evaluate(tr, s)
    assert after > 0.4 * before and after > -8.0, (before, after)  # e.g. -17 -> -3
    assert int(s.step) == 16 * PM_CFG.steps_per_call
    assert int(s.buffer.size) == 16 * PM_CFG.steps_per_call * PM_CFG.num_envs
    # updates start once the buffer holds learning_starts transitions, then updates_per_step each
    first = -(-PM_CFG.learning_starts // PM_CFG.num_envs)
    assert int(s.updates) == (int(s.step) - first + 1) * PM_CFG.updates_per_step
    assert tr.fns.update._cache_size() == 1


def test_ddpg_learns_point_mass_on_most_seeds(pm_run):
    """Seed 0 above is not the whole story: with this short budget (6400 transitions) DDPG improves on
    most seeds but diverges on some (seen: 3 of seeds 0..6).  The claim checked is the honest one, a
    majority of seeds 0..4 (seed 0 is ``pm_run``'s) at least halving the cost."""
    tr, s0, s = pm_run

    def learned(before, after):
        return after > 0.4 * before and after > -10.0

    ok = [learned(evaluate(tr, s0), evaluate(tr, s))]
    for seed in (1, 2, 3, 4):
        a0 = a = tr.init(jax.random.key(seed))
        for _ in range(16):
            a, _ = tr.update(a)
        ok.append(learned(evaluate(tr, a0), evaluate(tr, a)))
    assert sum(ok) >= 3, ok


def test_ddpg_export_matches_deterministic_actor(pm_run):
    tr, _, s = pm_run
    policy, params = export_policy(tr, s)
    assert isinstance(policy, NetworkPolicy)
    obs = jax.random.normal(jax.random.key(1), (16, 2))
    out = jax.vmap(lambda o: policy.output(params, o))(obs)
    np.testing.assert_allclose(out, jnp.tanh(tr.networks.actor.apply(s.actor_params, obs)), rtol=1e-6)
    np.testing.assert_allclose(jax.vmap(lambda o: policy.act(params, o))(obs), out)
    with pytest.raises(TypeError, match="BoxSpace"):
        make_train(PM_CFG, Chain())


def test_ddpg_determinism_and_checkpoint_resume(pm_run, tmp_path):
    tr, _, _ = pm_run

    def run(seed, n, state=None):
        s = tr.init(jax.random.key(seed)) if state is None else state
        for _ in range(n):
            s, _ = tr.update(s)
        return s

    a = run(3, 3)  # learning starts during call 2
    b = run(3, 3)
    c = run(4, 3)
    assert trees_equal(a.actor_params, b.actor_params) and trees_equal(a.buffer, b.buffer)
    assert not trees_equal(a.actor_params, c.actor_params)

    half = run(3, 2)
    path = tmp_path / "ddpg_pm"
    save_checkpoint(path, tr, half)
    resumed = run(3, 1, load_checkpoint(path, tr))
    for field in ("actor_params", "critic_params", "target_actor_params", "critic_opt_state",
                  "buffer", "env_state", "obs", "updates"):
        assert trees_equal(getattr(resumed, field), getattr(a, field)), field
    other = make_train(dataclasses.replace(PM_CFG, td3=True), PointMass())
    with pytest.raises(CheckpointError, match="algo"):
        load_checkpoint(path, other)


def test_td3_flag_uses_twin_critics_and_delays_the_actor():
    cfg = DDPGConfig(num_envs=4, buffer_size=256, batch_size=16, learning_starts=16,
                     steps_per_call=8, actor_hidden=(8,), critic_hidden=(8,), td3=True,
                     policy_delay=2, noise="ou", eval_envs=2, eval_steps=4)
    tr = make_train(cfg, PointMass())
    s = tr.init(jax.random.key(0))
    assert jax.tree_util.tree_leaves(s.critic_params)[0].shape[0] == 2
    s, m = tr.update(s)
    # 8 steps, learning from step 4 on (16 transitions) -> 5 gradient steps, actor on 0, 2, 4
    assert int(s.updates) == 5
    assert int(s.actor_opt_state[0].count) == 3 and int(s.critic_opt_state[0].count) == 5
    assert np.isfinite(float(m["critic_loss"])) and float(m["critic_loss"]) > 0
    assert float(jnp.abs(s.noise).sum()) > 0  # OU state carried
