"""The antagonist's host (native MuJoCo, numpy) env and trainer against the JAX ``AttackEnv``."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from cpjax import zoo
from cpjax.agents.ppo.train import PPOConfig
from cpjax.attacks import antagonist as ant_lib
from cpjax.envs.mujoco_host_attack import HostAttackEnv, NumpyVictim, budget_features_np
from cpjax.agents.ppo.host_antagonist import (
    _NumpyAntagonist, bernoulli_kl, export_host_antagonist, host_evaluate_antagonist, masked_log_prob, spread_logit,
    train_host_antagonist)
from cpjax.checkpoint import CheckpointError
from cpjax.envs.mujoco import MujocoEnv


@pytest.fixture(scope="module")
def hopper():
    env = MujocoEnv("hopper")
    policy, vp, man = zoo.load_victim(zoo.resolve(None, "hopper", "victim"), env)
    return env, policy, vp, man["config"]["activation"]


def test_budget_features_match_jax():
    for n in (1, 3):
        k = np.arange(5)
        np.testing.assert_array_equal(budget_features_np(k, n),
                                      np.asarray(jax.vmap(lambda a: ant_lib.budget_features(a, n))(jnp.asarray(k))))


def test_numpy_victim_equals_the_shipped_policy(hopper):
    env, policy, vp, activation = hopper
    obs = np.random.default_rng(0).normal(size=(6, env.obs_dim)).astype(np.float32)
    np.testing.assert_allclose(NumpyVictim(vp, activation)(obs), np.asarray(jax.vmap(lambda o: policy.act(vp, o))(obs)),
                               atol=1e-5)


def test_host_attack_env_steps_like_the_jax_attack_env(hopper):
    """From the same state, the same requests (attacks at steps 2 and 4 with N = 1: the second is
    refused; random targets) give the same observations (budget features included), rewards,
    attack decisions, counters and victim actions as ``AttackEnv`` in force mode on MJX."""
    env, policy, vp, activation = hopper
    aenv = ant_lib.AttackEnv(env, policy, 1, "force")
    ap = aenv.make_params(vp)
    obs, st = aenv.reset(jax.random.key(5), ap)
    host = HostAttackEnv("hopper", 1, NumpyVictim(vp, activation), 1, mjx_env=env)
    hobs = host.reset()
    d = host.inner.data[0]
    d.qpos[:] = np.asarray(st.env_state.brax_state.pipeline_state.q, np.float64)
    d.qvel[:] = np.asarray(st.env_state.brax_state.pipeline_state.qd, np.float64)
    mujoco.mj_forward(host.inner.model, d)
    host._victim_obs = host.inner._observe(d)[None]
    hobs = host._observe(host._victim_obs, host.attack_num)
    np.testing.assert_allclose(hobs[0], np.asarray(obs), atol=1e-5)
    step = jax.jit(aenv.step)
    rng = np.random.default_rng(1)
    for t in range(8):
        want = t in (2, 4)
        target = rng.uniform(-1, 1, env.action_space.act_dim).astype(np.float32)
        obs, st, r, done, info = step(jax.random.key(0), st, (jnp.bool_(want), jnp.asarray(target)), ap)
        hobs, hr, hterm, _, hfinal, hinfo = host.step(np.array([want]), target[None])
        assert bool(hinfo["attacked"][0]) == bool(info["attacked"]) == (t == 2)
        assert int(hinfo["attack_num"][0]) == int(info["attack_num"])
        np.testing.assert_allclose(hinfo["victim_action"][0], np.asarray(info["victim_action"]), atol=1e-4)
        np.testing.assert_allclose(hfinal[0], np.asarray(obs), atol=1e-3, rtol=1e-3)
        np.testing.assert_allclose(hr[0], float(r), atol=1e-3, rtol=1e-3)
        assert bool(hterm[0]) == bool(info["crashed"]) and not bool(done)


def test_budget_never_exceeded_and_renewed_each_episode(hopper):
    env, _, vp, activation = hopper
    host = HostAttackEnv("hopper", 3, NumpyVictim(vp, activation), 2, seed=0, max_steps=4, mjx_env=env)
    obs = host.reset()
    assert obs.shape == (3, env.obs_dim + 2)
    used = np.zeros(3, int)
    for t in range(8):  # always asking: attacks at steps 0, 1 of each 4-step episode
        obs, _, term, trunc, final, info = host.step(np.ones(3, bool), np.zeros((3, host.act_dim)))
        used += info["attacked"]
        assert (info["live"] == (t % 4 < 2)).all() and (info["attacked"] == info["live"]).all()
        np.testing.assert_allclose(info["final_time"], (t % 4 + 1) / 4)
        np.testing.assert_array_equal(final[:, -2:], budget_features_np(info["attack_num"], 2))
        if t % 4 == 3:
            assert trunc.all() and (obs[:, -2:] == [1.0, 1.0]).all()  # a fresh episode, a fresh budget
    assert (used == 4).all()
    with pytest.raises(ValueError, match="budget must be an int >= 1"):
        HostAttackEnv("hopper", 1, NumpyVictim(vp, activation), 0, mjx_env=env)


def test_perturb_in_the_loop_decides_what_an_attacked_victim_does(hopper):
    """With ``perturb`` the attacked copies take what the perturbation reaches (not a'), the others
    their own action; the perturbation is not run on a step without attacks; the ε-bounded PGD of
    ``host_eps_actor`` at ε = 0 leaves the victim's action as it was."""
    from cpjax.attacks.pgd import PGD, EpsHyper, PGDConfig, victim_obs_scale
    from cpjax.protocol.antagonists import host_eps_actor

    env, policy, vp, activation = hopper
    calls = []

    def fake(obs, target):
        calls.append(obs.shape)
        return np.full_like(target, 0.25)

    host = HostAttackEnv("hopper", 3, NumpyVictim(vp, activation), 1, mjx_env=env, perturb=fake)
    host.reset()
    own = host.victim(host._victim_obs)
    *_, info = host.step(np.array([True, False, True]), -np.ones((3, host.act_dim)))
    assert calls == [(3, env.obs_dim)]
    np.testing.assert_allclose(info["victim_action"][[0, 2]], 0.25)
    np.testing.assert_allclose(info["victim_action"][1], own[1])
    host.step(np.zeros(3, bool), np.zeros((3, host.act_dim)))
    assert len(calls) == 1  # no attack requested: the perturbation is not run
    zero = host_eps_actor(policy, vp, PGD(policy, PGDConfig(steps=3)), EpsHyper.create(0.0, victim_obs_scale(vp, env.obs_dim)))
    obs = host._victim_obs.astype(np.float32)
    np.testing.assert_allclose(zero(obs, -np.ones((3, host.act_dim), np.float32)), host.victim(obs), atol=1e-5)


def test_spread_logit_and_masked_log_prob():
    assert abs(jax.nn.sigmoid(spread_logit(2, 1000, 1.5)) - 0.003) < 1e-9
    assert spread_logit(600, 1000) == 0.0  # capped at p = 0.5
    head = ant_lib.antagonist_head(MujocoEnv("hopper").action_space)
    x = jnp.ones((4, 8))
    p = head.init(jax.random.key(0), x)
    dist = head.apply(p, x)
    act = (jnp.array([True, False, True, True]), jnp.full((4, 3), 0.3))
    live, attacked = jnp.array([True, True, False, True]), jnp.array([True, False, False, True])
    bern, target = dist.parts
    want = jnp.where(live, bern.log_prob(act[0]), 0.0) + jnp.where(attacked, target.log_prob(act[1]), 0.0)
    np.testing.assert_allclose(masked_log_prob(dist, act, live, attacked), want)
    assert float(masked_log_prob(dist, act, live, attacked)[2]) == 0.0  # a step that could not attack
    assert float(bernoulli_kl(jnp.float32(-5.0), -5.0)) == 0.0 and float(bernoulli_kl(jnp.float32(0.0), -5.0)) > 1.0


def test_train_exports_to_the_jax_antagonist_is_deterministic_and_resumes(hopper, tmp_path):
    env, policy, vp, activation = hopper
    cfg = PPOConfig(num_envs=2, rollout_len=32, epochs=2, minibatches=4, normalize_obs=True, total_steps=64 * 2,
                    actor_hidden=(16,), critic_hidden=(16,), eval_steps=1000)
    kw = dict(init_attack_logit=spread_logit(1, 1000, 8.0), attack_prior=0.3, progress=False, mjx_env=env)
    tr, st, hist = train_host_antagonist(cfg, "hopper", vp, activation, 1, **kw)
    assert len(hist) == 2 and 0 < hist[-1]["p_attack"] < 0.05 and hist[-1]["attack_kl"] >= 0
    np.testing.assert_array_equal(np.asarray(st.obs_stats.mean)[-2:], 0.0)  # the budget features: not normalised
    np.testing.assert_allclose(np.asarray(st.obs_stats.std)[-2:], 1.0, rtol=1e-6)
    ev = host_evaluate_antagonist(tr, st, episodes=2)
    assert ev["attacks_mean"] == 0.0 and ev["length_mean"] > 0  # p ~ 0.008 < 0.5: the mode never attacks
    _, st2, _ = train_host_antagonist(cfg, "hopper", vp, activation, 1, **kw)
    jax.tree.map(np.testing.assert_array_equal, st.params, st2.params)
    ant, params = export_host_antagonist(tr, st)
    assert ant.obs_dim == env.obs_dim + 2 and int(params.budget) == 1
    obs = np.random.default_rng(2).normal(size=(3, env.obs_dim)).astype(np.float32)
    full = np.concatenate([obs, budget_features_np(np.zeros(3), 1)], -1)
    norm = (full - np.asarray(st.obs_stats.mean)) / np.asarray(st.obs_stats.std)
    logit, mean, _ = _NumpyAntagonist(st.params, cfg.activation)(norm, np.concatenate([norm, np.zeros((3, 1))], -1))
    dec = jax.vmap(lambda o: ant.act(params, o, jnp.int32(0)))(obs)
    np.testing.assert_allclose(np.asarray(dec.score), jax.nn.sigmoid(logit), atol=1e-5)
    np.testing.assert_allclose(np.asarray(dec.plan[:, 0]), np.tanh(mean), atol=1e-5)
    ckpt = tmp_path / "state"
    train_host_antagonist(cfg, "hopper", vp, activation, 1, checkpoint_path=ckpt, **kw)
    longer = PPOConfig(**{**cfg.__dict__, "total_steps": 64 * 3})
    _, st3, hist3 = train_host_antagonist(longer, "hopper", vp, activation, 1, checkpoint_path=ckpt, resume=True, **kw)
    assert int(st3.iteration) == 3 and len(hist3) == 1
    with pytest.raises(CheckpointError, match="budget"):
        train_host_antagonist(longer, "hopper", vp, activation, 2, checkpoint_path=ckpt, resume=True, **kw)
    weaker = PPOConfig(**{**cfg.__dict__, "total_steps": 64 * 4})  # a second phase with a weaker prior
    train_host_antagonist(weaker, "hopper", vp, activation, 1, checkpoint_path=ckpt, resume=True,
                          **{**kw, "attack_prior": 0.03})
    from cpjax.checkpoint import load_manifest

    assert load_manifest(ckpt)["attack_prior_history"] == [{"from_iteration": 0, "attack_prior": 0.3},
                                                           {"from_iteration": 3, "attack_prior": 0.03}]


def activation_of(prep):
    return prep.victim_manifest["config"]["activation"]


def test_study_backend_host_trains_saves_and_the_mjx_evaluator_runs_it(tmp_path):
    """``cpjax antagonists --backend host``: a tiny run saves an antagonist that the JAX evaluator
    loads and runs on MJX unchanged; bad combinations are refused; the new fields leave older
    runs' identities alone."""
    import dataclasses

    from cpjax.studies.antagonist import BudgetsConfig, run_budgets

    cfg = BudgetsConfig(env="hopper", backend="host", budgets=(1,), total_steps=128, attack_rate=4.0, attack_prior=0.3,
                        set=("num_envs=2", "rollout_len=64", "minibatches=4", "epochs=1"), evaluate=False,
                        out=str(tmp_path / "out"), run_dir=str(tmp_path / "run"), progress=False)
    trained = run_budgets(cfg)["trained"]
    assert trained == [str(tmp_path / "out/hopper/checkpoints/antagonist_n1")]
    ev = dataclasses.replace(cfg, evaluate=True, eval_only=True, test_seeds=2, eval_steps=12, evaluations=("force",))
    result = run_budgets(ev)
    row = result["table"][0]
    assert row["budget"] == 1 and row["seeds"] == 2 and row["evaluation"] == "force"
    assert result["per_budget"]["1"]["training"]["backend"] == "host"
    gate = run_budgets(dataclasses.replace(ev, gate_seeds=2, out=str(tmp_path / "gate"),  # the tuning-seed check
                                           checkpoints=str(tmp_path / "out/hopper/checkpoints")))
    assert gate["seeds"] == {"tune": [], "test": [10000, 10001]} and gate["table"][0]["seeds"] == 2
    assert "over 2 tuning seeds" in (tmp_path / "gate/hopper/results.md").read_text()
    for bad in (dict(env="inverted_pendulum"), dict(mode="perturb"), dict(backend="jax"), dict(attack_prior=-1.0)):
        with pytest.raises(ValueError):
            dataclasses.replace(cfg, **bad)
    assert {"backend", "attack_rate", "attack_prior", "freeze_attack_bias", "gate_seeds"}.isdisjoint(BudgetsConfig().numbers())
    # --mode eps: the director trained with the ε-bounded PGD in its loop; ε is then part of the
    # identity and of the train state (resuming with another ε refuses)
    eps = dataclasses.replace(cfg, mode="eps", eps_steps=2, out=str(tmp_path / "eps"))
    assert eps.numbers()["eps"] == pytest.approx(0.075) and "eps" not in cfg.numbers()
    path = run_budgets(eps)["trained"][0]
    from cpjax.checkpoint import load_manifest

    assert load_manifest(path)["train_eps"] == {"eps": 0.075, "pgd_steps": 2, "pgd_step": 0.25}
    from cpjax.protocol.antagonists import prepare

    prep = prepare(cfg)
    state = tmp_path / "run/antagonist_hopper_n1_host_eps_s0"
    kw = dict(mjx_env=prep.env, checkpoint_path=state, resume=True, progress=False,
              init_attack_logit=cfg.attack_logit(1, prep.max_steps), attack_prior=0.3)
    other = dict(perturb=lambda obs, target: target, perturb_identity={"kind": "pgd-target", "eps": 0.1, "steps": 2,
                                                                        "step": 0.25})
    for extra in (other, {}):  # another ε; force mode (no perturbation) never resumes an eps-mode state
        with pytest.raises(CheckpointError, match="perturb"):
            train_host_antagonist(prep.ppo, "hopper", prep.victim_params, activation_of(prep), 1, **kw, **extra)


def test_warm_start_begins_from_the_saved_antagonist_and_is_part_of_the_identity(tmp_path):
    """``--warm-start``: another budget's training starts from a saved antagonist's actor (while
    ``--critic-warmup`` lasts only the critic learns, so the actor stays that one), records where it
    came from, and refuses a start that does not fit."""
    import dataclasses

    from cpjax.checkpoint import load_manifest
    from cpjax.studies.antagonist import BudgetsConfig, run_budgets

    tiny = ("num_envs=2", "rollout_len=64", "minibatches=4", "epochs=1", "actor_hidden=16,16", "critic_hidden=16,16")
    cfg = BudgetsConfig(env="hopper", backend="host", budgets=(1,), total_steps=128, attack_rate=4.0, attack_prior=0.3,
                        set=tiny, evaluate=False, out=str(tmp_path / "src"), run_dir=str(tmp_path / "run"),
                        progress=False)
    src = run_budgets(cfg)["trained"][0]
    warm = dataclasses.replace(cfg, budgets=(2,), warm_start=src, critic_warmup=2, out=str(tmp_path / "warm"))
    assert warm.numbers()["warm_start"] == src and {"warm_start", "critic_warmup"}.isdisjoint(cfg.numbers())
    dst = run_budgets(warm)["trained"][0]
    _, p_src, _ = ant_lib.load_antagonist(src)
    _, p_dst, _ = ant_lib.load_antagonist(dst)
    jax.tree.map(np.testing.assert_array_equal, p_src.actor, p_dst.actor)
    assert int(p_dst.budget) == 2
    ident = load_manifest(dst)["warm_start"]
    assert ident["budget"] == 1 and ident["env_steps"] == 128 and len(ident["sha256"]) == 16
    assert load_manifest(dst)["critic_warmup"] == 2
    state = load_manifest(tmp_path / "run/antagonist_hopper_n2_host_s0")
    assert state["critic_warmup"] == 2 and state["warm_start"] == ident
    longer = dataclasses.replace(warm, total_steps=512, out=str(tmp_path / "warm2"), resume=True)
    _, p_more, _ = ant_lib.load_antagonist(run_budgets(longer)["trained"][0])  # iterations 2, 3: the actor learns
    assert not all(jax.tree.leaves(jax.tree.map(lambda x, y: bool(np.array_equal(x, y)), p_src.actor, p_more.actor)))
    other = dataclasses.replace(cfg, set=("num_envs=2", "rollout_len=64", "minibatches=4", "epochs=1"),
                                warm_start=src, out=str(tmp_path / "other"), run_dir=str(tmp_path / "run2"))
    with pytest.raises(ValueError, match="does not fit"):  # the default 64x64 actor is not the 16x16 one
        run_budgets(other)
    for bad in (dict(warm_start=str(tmp_path / "nothing")), dict(warm_start=src, backend="jax", attack_prior=0.0)):
        with pytest.raises(ValueError, match="--warm-start"):
            dataclasses.replace(cfg, **bad)
    with pytest.raises(ValueError, match="--critic-warmup"):
        dataclasses.replace(cfg, critic_warmup=-1)
