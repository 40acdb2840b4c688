"""Sharded over devices == unsharded: CP candidates, a study's seeds, data-parallel PPO.

CI runs pytest with ``XLA_FLAGS=--xla_force_host_platform_device_count=2``: two CPU "devices".  With
one device the tests that need two are skipped; the helpers are still tested.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax import sharding
from cpjax.agents.ppo.train import PPOConfig, make_train
from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint
from cpjax.attacks.episode import AttackParams, EpisodeConfig, make_episode_fn
from cpjax.models.dynamics import SimulatorPredictor
from cpjax.planners.enumerate import Enumerate
from cpjax.protocol.study import Seeds, Study, episode_rows

from fakes import CRITICAL_T, CliffEnv, SeededCliffEnv, ZeroPolicy, divergence_x

two = pytest.mark.skipif(jax.device_count() < 2, reason="needs >= 2 devices (XLA_FLAGS=--xla_force_host_platform_device_count=2)")


def assert_trees_close(a, b, atol=0.0):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        if atol:
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=atol)
        else:
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# ---------------------------------------------------------------------------------------- helpers
def test_pad_unpad_and_device_counts():
    keys = jax.vmap(jax.random.key)(jnp.arange(5))
    tree = {"k": keys, "x": jnp.arange(10.0).reshape(5, 2)}
    padded, b = sharding.pad_batch(tree, 4)
    assert b == 5 and padded["x"].shape == (8, 2) and padded["k"].shape == (8,)
    np.testing.assert_array_equal(padded["x"][5:], np.tile([[8.0, 9.0]], (3, 1)))  # copies of the last entry
    back = sharding.unpad(padded, b)
    np.testing.assert_array_equal(jax.random.key_data(back["k"]), jax.random.key_data(keys))
    np.testing.assert_array_equal(back["x"], tree["x"])
    assert sharding.pad_batch(tree, 5)[0] is tree
    n = jax.device_count()
    assert sharding.resolve_devices("all") == sharding.resolve_devices(0) == n and sharding.resolve_devices("1") == 1
    for bad in (n + 1, -1, "two"):
        with pytest.raises(ValueError, match="devices"):
            sharding.resolve_devices(bad)
    mesh = sharding.make_mesh(1)
    placed, b = sharding.shard_batch(tree, mesh)
    assert b == 5 and placed["x"].sharding.spec == jax.sharding.PartitionSpec(sharding.AXIS)
    with pytest.raises(ValueError, match="devices must be >= 0"):
        CPConfig(devices=-1).validate()
    pinned = jax.device_put(jnp.arange(3.0), jax.devices()[-1])
    free = sharding.uncommitted({"a": pinned, "n": 1})
    assert pinned.committed and not free["a"].committed and free["n"] == 1
    np.testing.assert_array_equal(free["a"], pinned)


@two
def test_shard_batch_pads_or_refuses():
    mesh = sharding.make_mesh(2)
    x, b = sharding.shard_batch(jnp.arange(3.0), mesh)
    assert b == 3 and x.shape == (4,) and len(x.sharding.device_set) == 2
    with pytest.raises(ValueError, match="does not split over 2 devices"):
        sharding.shard_batch(jnp.arange(3.0), mesh, pad=False)


# ------------------------------------------------------------------------------- CP candidates
def _cliff_cp(devices, chunk, select="argmax", horizon=1, env=None, axis=""):
    env = env or CliffEnv()
    # DAM = 10 |a| at the critical step: the largest (a = 1) is the last candidate, the first
    # above Δ = 5 the fifth: both lie in the second device's share
    acts = np.linspace(-0.3, 1.0, 7, dtype=np.float32)[:, None]
    planner = Enumerate(acts, horizon=horizon)
    cfg = CPConfig(horizon_n=horizon, horizon_m=2, chunk_size=chunk, select=select, devices=devices, axis=axis)
    return env, CriticalPoint(cfg, SimulatorPredictor(env), ZeroPolicy(env.action_space), divergence_x, planner)


@two
@pytest.mark.parametrize("chunk", [0, 2])
def test_cp_candidates_sharded_equal_unsharded_on_the_cliff(chunk):
    env, cp1 = _cliff_cp(1, chunk)
    _, cp2 = _cliff_cp(2, chunk)
    _, first1 = _cliff_cp(1, chunk, "first")
    _, first2 = _cliff_cp(2, chunk, "first")
    assert cp2.chunking(None, None, None)[1] % 2 == 0
    obs, state = env.reset(jax.random.key(0), env.default_params)
    state = state.replace(t=jnp.int32(CRITICAL_T))
    obs = env.observe(state, env.default_params)
    params = CPParams(delta=jnp.float32(5.0), predictor=env.default_params)
    key = jax.random.key(1)
    dmap = lambda cp: jax.jit(lambda p: cp.damage_map(p, key, state, obs, None))(params)  # noqa: E731
    np.testing.assert_array_equal(dmap(cp2), dmap(cp1))
    ev = lambda cp: jax.jit(lambda p: cp.evaluate(p, key, state, None))(params)  # noqa: E731
    e1, e2 = ev(cp1), ev(cp2)
    for k in ("best_dam", "best_idx", "first_idx", "first_dam", "t_base"):
        np.testing.assert_array_equal(e2[k], e1[k])
    assert int(e2["best_idx"]) == 6 and int(e2["first_idx"]) == 4
    plan = lambda cp: jax.jit(lambda p: cp.plan(p, key, state, obs, None))(params)  # noqa: E731
    chex.assert_trees_all_equal(plan(cp2), plan(cp1))
    chex.assert_trees_all_equal(plan(first2), plan(first1))
    assert float(plan(first2).plan[0, 0]) == pytest.approx(np.linspace(-0.3, 1.0, 7)[4])


@two
def test_cp_candidates_sharded_in_a_batch_of_attacked_episodes():
    """Inside the episode driver (vmap over episodes, cond, scan): the same metrics and traces."""
    env, cp1 = _cliff_cp(1, 3, "first", horizon=2)  # K = 49 over 2 devices: padding on the last
    _, cp2 = _cliff_cp(2, 3, "first", horizon=2)
    cfg = EpisodeConfig(max_steps=12, force=True, record=True)
    keys = jax.random.split(jax.random.key(0), 3)
    ap = AttackParams(scheduler=CPParams(jnp.float32(1.0), env.default_params), budget=jnp.int32(2))
    out1 = jax.jit(make_episode_fn(cfg, env, cp1.policy, cp1, None))(keys, env.default_params, None, ap)
    out2 = jax.jit(make_episode_fn(cfg, env, cp2.policy, cp2, None))(keys, env.default_params, None, ap)
    chex.assert_trees_all_equal(out2, out1)
    assert np.asarray(out1[0].crashed).all()


@two
def test_cp_candidates_sharded_on_the_driving_env():
    """The shipped driving model and victim, N = 2 over 5 steering values (K = 25): same DAMs and decision."""
    from cpjax import zoo

    s = zoo.build_cp_attack("driving", predictor="model", n=2, m=3, perturbation="force")
    obs, state = s.env.reset(jax.random.key(0), s.env_params)
    planner = Enumerate(np.linspace(-1, 1, 5, dtype=np.float32)[:, None], horizon=2)
    sched = s.scheduler
    mk = lambda d: CriticalPoint(CPConfig(horizon_n=2, horizon_m=3, select="first", devices=d),  # noqa: E731
                                 sched.predictor, s.policy, sched.divergence, planner)
    cp1, cp2 = mk(1), mk(2)
    params = CPParams(delta=jnp.float32(0.02), predictor=s.predictor_params)
    key = jax.random.key(0)

    run = lambda cp: jax.jit(lambda p: (cp.damage_map(p, key, state, obs, s.victim_params),  # noqa: E731
                                        cp.plan(p, key, state, obs, s.victim_params)))(params)
    (d1, dec1), (d2, dec2) = run(cp1), run(cp2)
    np.testing.assert_allclose(d2, d1, rtol=1e-6, atol=1e-7)
    assert bool(dec2.attack) == bool(dec1.attack)
    np.testing.assert_array_equal(dec2.plan, dec1.plan)
    np.testing.assert_allclose(dec2.score, dec1.score, rtol=1e-6)


# ----------------------------------------------------------------------------------- study seeds
@two
def test_study_seeds_sharded_equal_unsharded():
    """5 seeds over 2 devices (padded to 6, the padding dropped): the attack, its control, the reference."""
    env, cp = _cliff_cp(1, 0)
    policy = cp.policy
    mk = lambda d: Study(env, env.default_params, policy, None, cp, None, None, max_steps=12, force=True, devices=d)  # noqa: E731
    s1, s2 = mk(1), mk("all")
    seeds = Seeds.split(0, 5).test
    knob = CPParams(jnp.float32(5.0), env.default_params)
    m1, m2 = s1.run("attack", seeds, knob, 1), s2.run("attack", seeds, knob, 1)
    chex.assert_trees_all_equal(m2, m1)
    assert np.asarray(m2.ret).shape == (5,) and np.asarray(m2.crashed).all()
    rows = episode_rows(m1, seeds)
    ref1, ref2 = s1.reference(seeds), s2.reference(seeds)
    assert ref2 == ref1
    assert s2.control(rows, ref2, knob) == s1.control(rows, ref1, knob)
    assert all(n == 1 for n in s2.compiles().values()), s2.compiles()
    _, cp_sharded = _cliff_cp(2, 0)
    with pytest.raises(ValueError, match="not both"):
        Study(env, env.default_params, policy, None, cp_sharded, None, None, max_steps=12, force=True, devices=2)


def test_sweep_devices_option_does_not_change_the_run_identity():
    from cpjax.config import parse
    from cpjax.protocol.sweep import SweepConfig
@two
@pytest.mark.parametrize("rows, select", [(1, "first"), (2, "argmax"), (4, "argmax")])
def test_study_on_a_2d_mesh_equals_unsharded(rows, select):
    """Seeds over the mesh's rows (processes), each decision's 7 candidates over a row's devices
    (3 + 4 over two: the chosen ones in the second share); 5 seeds, padded to a multiple of the rows."""
    if jax.device_count() % rows:
        pytest.skip(f"{rows} rows need a multiple of {rows} devices")
    env = SeededCliffEnv()
    mesh = sharding.make_mesh_2d(rows)
    _, cp1 = _cliff_cp(1, 0, select, env=env)
    _, cp2 = _cliff_cp(mesh.shape[sharding.DEV], 0, select, env=env, axis=sharding.DEV)
    mk = lambda cp, mesh: Study(env, env.default_params, cp.policy, None, cp, None, None, max_steps=12,  # noqa: E731
                                force=True, mesh=mesh)
    s1, s2 = mk(cp1, None), mk(cp2, mesh)
    seeds = Seeds.split(0, 5).test
    knob = CPParams(jnp.float32(0.5), env.default_params)
    m1, m2 = s1.run("attack", seeds, knob, 1), s2.run("attack", seeds, knob, 1)
    chex.assert_trees_all_equal(m2, m1)
    assert len(set(np.asarray(m2.ret).tolist())) == 5  # every seed its own episode
    rows1 = episode_rows(m1, seeds)
    ref1, ref2 = s1.reference(seeds), s2.reference(seeds)
    assert ref2 == ref1
    assert s2.control(rows1, ref2, knob) == s1.control(rows1, ref1, knob)
    with pytest.raises(ValueError, match="CPConfig\\(axis='dev'"):
        mk(cp1, mesh)
    with pytest.raises(ValueError, match="only on a study's 2-D mesh"):
        mk(cp2, None)
    with pytest.raises(ValueError, match="rows must be a multiple"):
        sharding.make_mesh_2d(3)


@two
def test_eps_table_batches_sharded_equal_unsharded():
    """``cpjax eps-table --devices``: a fixed-size batch (the last one padded) split over 2 devices."""
    from cpjax.protocol.eps_task import _Batched

    env, cp = _cliff_cp(1, 0)
    fn = make_episode_fn(EpisodeConfig(max_steps=12, force=True), env, cp.policy, cp, None)
    mesh = sharding.make_mesh(2)
    mk = lambda f, mesh: _Batched(jax.jit(f), 4, env.default_params, None, "cp", False, mesh=mesh)  # noqa: E731
    one, split = mk(fn, None), mk(sharding.shard_batched(fn, mesh, (0, None, None, 0), out_axis=(0, 1)), mesh)
    seeds = list(range(5))  # two batches of 4, the second padded
    params = [AttackParams(scheduler=CPParams(jnp.float32(d), env.default_params), budget=jnp.int32(1),
                           perturb=jnp.zeros(())) for d in (5.0, 5.0, 50.0, 5.0, 50.0)]
    m1, m2 = one(seeds, params), split(seeds, params)
    chex.assert_trees_all_equal(m2, m1)
    assert [bool(m.crashed) for m in m2] == [True, True, False, True, False]  # each episode its own knob
    assert split.calls == 2 and split.fn._cache_size() == 1


@two
def test_antagonist_evaluation_sharded_equals_unsharded():
    """``cpjax antagonists --devices``: the test seeds (and the control's) split over 2 devices."""
    from cpjax.agents.ppo.networks import Actor
    from cpjax.attacks.antagonist import Antagonist, AttackEnv
    from cpjax.studies.antagonist import evaluate_under_protocol

    env = CliffEnv()
    victim = ZeroPolicy(env.action_space)
    aenv = AttackEnv(env, victim, budget_n=2)
    ant = Antagonist(Actor((8,), aenv.head(init_attack_logit=0.0)), env.action_space, env.obs_dim)  # p = 0.5
    trained = {2: (ant, ant.init(jax.random.key(0), 2))}
    run = lambda d: evaluate_under_protocol(env, env.default_params, victim, None, trained,  # noqa: E731
                                            {"force": (None, jnp.zeros(()))}, Seeds.split(0, 5), 12, devices=d)
    r1, r2 = run(1), run(2)
    assert r2["reference"] == r1["reference"] and r2["budgets"] == r1["budgets"]
    assert len({c["first_attack"] for c in r2["budgets"][2]["force"]["control"]}) > 1  # rows in their order


def test_the_devices_options_do_not_change_the_run_identity():
    from cpjax.cli import parse
    from cpjax.studies.sweep import SweepConfig

    cfg = parse(SweepConfig, ["--devices", "all"])
    assert cfg.devices == "all" and "devices" not in cfg.numbers()
    assert cfg.numbers() == SweepConfig().numbers()
    from cpjax.studies.antagonist import BudgetsConfig
    from cpjax.studies.eps_table import EpsTableConfig

    for cls in (EpsTableConfig, BudgetsConfig):
        assert cls(devices="all").numbers() == cls().numbers(), cls
        with pytest.raises(ValueError, match="--devices must be 'all' or an int >= 1"):
            cls(devices="0.5")


# -------------------------------------------------------------------------------------------- PPO
PPO_CFG = PPOConfig(num_envs=8, rollout_len=16, epochs=1, minibatches=2, lr=3e-3, actor_hidden=(16,),
                    critic_hidden=(16,), normalize_obs=True, eval_envs=4, eval_steps=20)


@two
def test_ppo_data_parallel_follows_the_single_device_run():
    from cpjax.envs.toy import PointMass

    def run(devices):
        tr = make_train(PPO_CFG, PointMass(), devices=devices)
        s = tr.init(jax.random.key(0))
        hist = []
        for _ in range(3):  # 3 iterations
            s, m = tr.update(s)
            hist.append(m)
        return s, hist

    (s1, h1), (s2, h2) = run(1), run(2)
    assert len(s2.obs.sharding.device_set) == 2 and s2.obs.sharding.spec == jax.sharding.PartitionSpec(sharding.AXIS)
    assert_trees_close(s2.params, s1.params, atol=1e-5)
    assert_trees_close(s2.obs_stats, s1.obs_stats, atol=1e-4)
    np.testing.assert_allclose(s2.obs, s1.obs, atol=1e-4)
    for a, b in zip(h1, h2):
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_allclose(b[k], a[k], rtol=1e-4, atol=1e-5, err_msg=k)
    with pytest.raises(ValueError, match="multiples of the device count"):
        make_train(PPOConfig(num_envs=3, rollout_len=4, minibatches=1), PointMass(), devices=2)


@two
def test_antagonist_budgets_data_parallel_follow_the_single_device_run():
    """The antagonist's PPO vmapped over budgets, each budget's envs split over 2 devices."""
    from cpjax.attacks.antagonist import AttackEnv, train_budgets

    env = CliffEnv()
    aenv = AttackEnv(env, ZeroPolicy(env.action_space), budget_n=1)
    params = aenv.make_params(None)
    cfg = PPOConfig(num_envs=8, rollout_len=12, epochs=1, minibatches=2, lr=3e-3, actor_hidden=(16,),
                    critic_hidden=(16,), eval_envs=4, eval_steps=12, total_steps=8 * 12 * 2)
    _, s1, h1 = train_budgets(cfg, aenv, params, (1, 2), progress=False)
    _, s2, h2 = train_budgets(cfg, aenv, params, (1, 2), progress=False, devices=2)
    assert len(s2.obs.sharding.device_set) == 2
    assert_trees_close(s2.params, s1.params, atol=1e-5)
    np.testing.assert_allclose(h2[-1]["episode_return/n2"], h1[-1]["episode_return/n2"], rtol=1e-4, atol=1e-5)
