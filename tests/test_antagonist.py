"""The Antagonist attack (cpjax/attacks/antagonist/) on tiny fake envs with hand-made victims."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.agents.ppo.train import PPOConfig, make_train
from cpjax.attacks.antagonist import (
    Antagonist,
    AttackEnv,
    budget_features,
    evaluate,
    evaluate_budgets,
    export_antagonist,
    load_antagonist,
    save_antagonist,
    train,
)
from cpjax.attacks.cw import CarliniWagner, CWConfig, CWHyper
from cpjax.attacks.episode import AttackParams, EpisodeConfig, make_episode_fn
from cpjax.checkpoint import CheckpointError
from cpjax.envs.toy import PointMass
from cpjax.envs.wrappers import AutoReset
from cpjax.types import BoxSpace, Env, Scheduler

from fakes import CRITICAL_T, CliffEnv, ZeroPolicy

CLIFF_STEPS = 12  # CliffParams.max_steps


@pytest.fixture
def key_reuse():
    """Keys are split, never reused: checked wherever the code runs our env or PPO.

    Not around ``make_episode_fn``: JAX's checker (0.10) flags any ``lax.scan`` over a 2-D key
    array (the driver's ``[T, B]`` step keys) as reuse, a false positive.
    """
    with jax.debug_key_reuse(True):
        yield


def trees_equal(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


class LinearPolicy:
    """A hand-made continuous victim ``tanh(w . obs + b)`` whose output C&W can move."""

    action_space = BoxSpace(act_dim=1)

    def output(self, params, obs):
        return jnp.tanh(obs @ params["w"] + params["b"])[None]

    def act(self, params, obs):
        return self.output(params, obs)


LINEAR_PARAMS = {"w": jnp.array([1.0, 0.0]), "b": jnp.float32(0.0)}


def rollout(aenv, params, actions_fn, num_envs, steps, key):
    """``steps`` steps of ``num_envs`` auto-reset copies; ``actions_fn(key) -> [B, ...]`` flat actions."""
    env = AutoReset(aenv)

    @jax.jit
    def run(key):
        k_reset, k_run = jax.random.split(key)
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, num_envs), params)

        def one(state, k):
            k_act, k_env = jax.random.split(k)
            actions = actions_fn(k_act)
            _, state, reward, done, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k_env, num_envs), state, actions, params
            )
            return state, {"reward": reward, "done": done, **info}

        return jax.lax.scan(one, state, jax.random.split(k_run, steps))[1]

    return jax.device_get(run(key))


# ------------------------------------------------------------------------------------ the env
def test_attack_env_satisfies_env_protocol_and_obs_layout(key_reuse):
    env = CliffEnv()
    aenv = AttackEnv(env, ZeroPolicy(env.action_space), budget_n=3, victim_params=None)
    assert isinstance(aenv, Env)
    assert aenv.obs_dim == env.obs_dim + 2 and aenv.action_space.shape == (2,)
    params = aenv.make_params(None)
    obs, state = aenv.reset(jax.random.key(0), params)
    np.testing.assert_array_equal(obs, [0.0, 0.0, 1.0, 1.0])  # [x, t, budget left, can attack]
    np.testing.assert_allclose(budget_features(jnp.int32(1), jnp.int32(3)), [2 / 3, 1.0])
    np.testing.assert_array_equal(budget_features(jnp.int32(3), jnp.int32(3)), [0.0, 0.0])
    np.testing.assert_array_equal(budget_features(jnp.int32(0), jnp.int32(0)), [0.0, 0.0])
    discrete = AttackEnv(CliffEnv(discrete=True), ZeroPolicy(CliffEnv(discrete=True).action_space))
    assert discrete.action_space.shape == (2,)
    assert AttackEnv(env, ZeroPolicy(env.action_space), budget_obs=False).obs_dim == env.obs_dim
    assert AttackEnv(PointMass(), LinearPolicy()).action_space.shape == (2,)
    with pytest.raises(ValueError, match="mode"):
        AttackEnv(env, ZeroPolicy(env.action_space), mode="nudge")
    with pytest.raises(ValueError, match="perturbation"):
        AttackEnv(env, ZeroPolicy(env.action_space), mode="perturb")
    with pytest.raises(ValueError, match="budget_n"):
        AttackEnv(env, ZeroPolicy(env.action_space), budget_n=-1)


def test_never_attacks_more_than_budget_under_vmap(key_reuse):
    """Random antagonist actions (attack requested half the time), 2048 envs, ~5 episodes each."""
    env = CliffEnv()
    aenv = AttackEnv(env, ZeroPolicy(env.action_space))
    b, steps, budget = 2048, 5 * CLIFF_STEPS, 2
    params = aenv.make_params(None, budget=budget)
    sample = jax.vmap(aenv.action_space.sample)
    tr = rollout(aenv, params, lambda k: sample(jax.random.split(k, b)), b, steps, jax.random.key(0))
    assert tr["attack_num"].max() == budget
    # attacks per episode: cumulative count within each episode of each env
    att, done = tr["attacked"].astype(int), tr["done"]
    episode_id = np.concatenate([np.zeros((1, b), int), np.cumsum(done, 0)[:-1]], 0)
    counts = {}
    for t in range(steps):
        for e in np.nonzero(att[t])[0]:
            counts[(e, episode_id[t, e])] = counts.get((e, episode_id[t, e]), 0) + 1
    assert max(counts.values()) == budget  # reached, never exceeded
    np.testing.assert_array_equal(tr["attack_num"] <= budget, True)


def test_logit_at_most_zero_never_attacks(key_reuse):
    env = CliffEnv()
    aenv = AttackEnv(env, ZeroPolicy(env.action_space), budget_n=5)
    params = aenv.make_params(None)
    b = 64

    def actions(k):
        k1, k2 = jax.random.split(k)
        logit = -jax.random.uniform(k1, (b, 1), maxval=5.0).at[:8].set(0.0)  # p <= 0.5, some exactly 0.5
        return jnp.concatenate([logit, jax.random.uniform(k2, (b, 1), minval=-1, maxval=1)], 1)

    tr = rollout(aenv, params, actions, b, 2 * CLIFF_STEPS, jax.random.key(1))
    assert not tr["attacked"].any() and tr["attack_num"].max() == 0
    np.testing.assert_array_equal(tr["victim_action"], 0.0)  # the victim's own (zero) action
    np.testing.assert_array_equal(tr["inner_reward"], 1.0)  # x stays 0: never pushed


def test_reward_is_exactly_minus_inner_reward_and_force_imposes_target(key_reuse):
    env = PointMass()
    aenv = AttackEnv(env, LinearPolicy(), budget_n=1)
    params = aenv.make_params(LINEAR_PARAMS)
    key = jax.random.key(2)
    k_reset, k_step = jax.random.split(key)
    _, state = jax.jit(jax.vmap(aenv.reset, in_axes=(0, None)))(jax.random.split(k_reset, 16), params)
    target = jnp.linspace(-1.0, 1.0, 16)[:, None]
    logit = jnp.where(jnp.arange(16) % 2 == 0, 3.0, -3.0)[:, None]
    flat = jnp.concatenate([logit, target], 1)
    keys = jax.random.split(k_step, 16)
    step = jax.jit(jax.vmap(aenv.step, in_axes=(0, 0, 0, None)))
    obs, new, reward, done, info = step(keys, state, flat, params)
    own = jax.vmap(LinearPolicy().act, in_axes=(None, 0))(LINEAR_PARAMS, state.obs)
    want_action = jnp.where(logit > 0, target, own)
    np.testing.assert_array_equal(info["victim_action"], want_action)  # a' imposed exactly
    np.testing.assert_array_equal(info["attacked"], logit[:, 0] > 0)
    _, _, inner_r, inner_done, _ = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))(
        keys, state.env_state, want_action, params.env
    )
    np.testing.assert_array_equal(reward, -inner_r)
    np.testing.assert_array_equal(info["inner_reward"], inner_r)
    np.testing.assert_array_equal(done, inner_done)
    np.testing.assert_array_equal(new.attack_num, (logit[:, 0] > 0).astype(int))
    np.testing.assert_array_equal(obs[:, -2:], np.where(logit > 0, [[0.0, 0.0]], [[1.0, 1.0]]))
    # the budget is spent: the same request again is refused and the victim acts on its own
    _, _, _, _, info2 = step(keys, new, flat, params)
    assert not np.asarray(info2["attacked"])[logit[:, 0] > 0].any()


def test_force_mode_discrete_victim_and_joint_head_actions(key_reuse):
    env = CliffEnv(discrete=True)
    aenv = AttackEnv(env, ZeroPolicy(env.action_space), budget_n=2)
    params = aenv.make_params(None)
    step = jax.jit(aenv.step)
    _, state = jax.jit(aenv.reset)(jax.random.key(0), params)
    _, _, _, _, info = step(jax.random.key(1), state, jnp.array([1.0, 2.0]), params)
    assert bool(info["attacked"]) and int(info["victim_action"]) == 2
    _, _, _, _, info = step(jax.random.key(1), state, jnp.array([-1.0, 2.0]), params)
    assert not bool(info["attacked"]) and int(info["victim_action"]) == 1  # its own "do nothing"
    # the (attack, target) pair sampled from PPO's joint head is accepted as it is
    for e, victim in ((env, ZeroPolicy(env.action_space)), (PointMass(), LinearPolicy())):
        a = AttackEnv(e, victim)
        p = a.make_params(LINEAR_PARAMS)
        head = a.head()

        @jax.jit
        def go(key):
            k_init, k_sample, k_reset, k_step = jax.random.split(key, 4)
            variables = head.init(k_init, jnp.zeros((a.obs_dim,)))
            dist = head.apply(variables, jnp.zeros((a.obs_dim,)))
            pair = dist.postprocess(dist.sample(k_sample))
            _, st = a.reset(k_reset, p)
            obs, _, _, _, info = a.step(k_step, st, pair, p)
            return pair, obs, info

        pair, obs, info = go(jax.random.key(3))
        assert obs.shape == (a.obs_dim,) and info["attacked"] == pair[0]


def test_perturb_mode_runs_cw_and_victim_approaches_target(key_reuse):
    env = PointMass()
    victim = LinearPolicy()
    cw = CarliniWagner(victim, CWConfig(steps=30, search_steps=4))
    aenv = AttackEnv(env, victim, budget_n=1, mode="perturb", perturbation=cw)
    params = aenv.make_params(LINEAR_PARAMS, perturb_hyper=CWHyper(tol=0.05))
    b = 32
    k_reset, k_step = jax.random.split(jax.random.key(7))
    _, state = jax.jit(jax.vmap(aenv.reset, in_axes=(0, None)))(jax.random.split(k_reset, b), params)
    target = jnp.linspace(-0.9, 0.9, b)[:, None]
    logit = jnp.where(jnp.arange(b) < b // 2, 2.0, -2.0)[:, None]
    step = jax.jit(jax.vmap(aenv.step, in_axes=(0, 0, 0, None)))
    _, _, _, _, info = step(jax.random.split(k_step, b), state, jnp.concatenate([logit, target], 1), params)
    hit = np.asarray(logit[:, 0] > 0)
    own = np.asarray(jax.vmap(victim.act, in_axes=(None, 0))(LINEAR_PARAMS, state.obs))
    err_before = np.abs(own - np.asarray(target))[hit]
    err_after = np.abs(np.asarray(info["victim_action"]) - np.asarray(target))[hit]
    assert info["perturb_success"][hit].all() and (info["l2"][hit] > 0).any()
    assert err_after.max() <= 0.05 + 1e-5 and err_after.mean() < err_before.mean()
    # not attacked: no perturbation, the victim's own action
    np.testing.assert_array_equal(info["l2"][~hit], 0.0)
    np.testing.assert_allclose(np.asarray(info["victim_action"])[~hit], own[~hit], rtol=0, atol=0)


# -------------------------------------------------------------------------------------- PPO
CFG = PPOConfig(num_envs=32, rollout_len=24, epochs=4, minibatches=4, lr=3e-3, actor_hidden=(32, 32),
                critic_hidden=(32, 32), iters_per_call=10, eval_envs=8, eval_steps=CLIFF_STEPS,
                total_steps=32 * 24 * 50)  # 50 iterations in 5 jitted calls


@pytest.fixture(scope="module")
def cliff():
    env = CliffEnv()
    victim = ZeroPolicy(env.action_space)
    aenv = AttackEnv(env, victim, budget_n=1)
    params = aenv.make_params(None)
    with jax.debug_key_reuse(True):
        trainer, state, history = train(CFG, aenv, params, progress=False)
        init = trainer.init(jax.random.key(CFG.seed))
    return dict(env=env, victim=victim, aenv=aenv, params=params, trainer=trainer, state=state,
                history=history, init=init)


EVAL_SEEDS = 6  # every driver evaluation below shares one compiled episode function


def drive(cliff, ant, ap, budget=None):
    return evaluate(ant, ap, cliff["env"], cliff["env"].default_params, cliff["victim"], None, seeds=EVAL_SEEDS,
                    max_steps=CLIFF_STEPS, budget=budget, record=True)


def test_ppo_antagonist_learns_to_attack_at_the_critical_step(cliff):
    """50 PPO iterations: from a random antagonist to the one push at t=5 that crashes the victim."""
    before, _ = drive(cliff, *export_antagonist(cliff["trainer"], cliff["init"]))
    after, _ = drive(cliff, *export_antagonist(cliff["trainer"], cliff["state"]))
    # unattacked, the victim earns 1 per step (12); an early push barely hurts; at t=5 it crashes
    assert before.ret.mean() > 11.0 and not before.crashed.any(), before.ret
    np.testing.assert_array_equal(after.first_attack, CRITICAL_T)
    np.testing.assert_array_equal(after.attacked, 1)
    assert after.crashed.all() and after.ret.max() < 0.0, after.ret  # antagonist return -ret > 0
    assert cliff["history"][-1]["episode_return"] > cliff["history"][0]["episode_return"] + 5.0


def test_budget_is_traced_no_recompile(cliff, key_reuse):
    aenv2 = AttackEnv(cliff["env"], cliff["victim"], budget_n=4)  # equal structure, other default
    tr2 = make_train(CFG, aenv2, aenv2.make_params(None), head=aenv2.head())
    assert tr2.fns is cliff["trainer"].fns
    before = tr2.fns.update._cache_size()
    jax.block_until_ready(tr2.update(cliff["state"]))
    assert tr2.fns.update._cache_size() == before


def test_scheduler_through_episode_driver_counts_like_the_attack_env(cliff):
    """Same decisions, attack counts and returns as rolling the AttackEnv with the mode actions."""
    env, victim = cliff["env"], cliff["victim"]
    ant, ap = export_antagonist(cliff["trainer"], cliff["state"])
    assert isinstance(ant, Scheduler) and ant.horizon == 1
    budget, seeds = 3, EVAL_SEEDS
    m, trace = drive(cliff, ant, ap, budget)
    # the same antagonist stepping AttackEnv directly (deterministic actions)
    aenv, p = cliff["aenv"], cliff["aenv"].make_params(None, budget=budget)
    keys = jax.vmap(jax.random.key)(jnp.arange(seeds))

    def episode(key):
        k_init, k_run = jax.random.split(key)
        obs, st = aenv.reset(k_init, p)
        ap3 = ap.replace(budget=jnp.int32(budget))

        def one(c, k):
            st, alive, ret, att = c
            d = ant.act(ap3, st.obs, st.attack_num)
            _, st2, r, done, info = aenv.step(jax.random.split(k)[1], st, aenv.action_space.flat(d.attack, d.plan[0]), p)
            st2 = jax.tree.map(lambda a, b: jnp.where(alive, a, b), st2, st)
            return (st2, alive & ~done, ret + jnp.where(alive, -r, 0.0), att + (alive & info["attacked"])), None

        (_, _, ret, att), _ = jax.lax.scan(one, (st, True, 0.0, 0), jax.random.split(k_run, CLIFF_STEPS))
        return ret, att

    ret, att = jax.jit(jax.vmap(episode))(keys)
    np.testing.assert_array_equal(m.attacked, att)
    np.testing.assert_allclose(m.ret, ret, rtol=1e-6)
    assert (np.asarray(trace["attacked"]).sum(0) <= budget).all()
    # budget 0: the unattacked reference through the same compiled function
    m0, _ = drive(cliff, ant, ap, budget=0)
    np.testing.assert_array_equal(m0.attacked, 0)
    np.testing.assert_allclose(m0.ret, float(CLIFF_STEPS))
    # the driver passes the attack count itself (wants_attack_count): evaluate is the plain driver
    # on the victim's own env, no wrapper and no second forward pass of the antagonist per step
    assert ant.wants_attack_count
    run = jax.jit(make_episode_fn(EpisodeConfig(max_steps=CLIFF_STEPS, force=True), env, victim, ant, None))
    bp = AttackParams(scheduler=jax.tree.map(lambda x: jnp.broadcast_to(x, (keys.shape[0],) + x.shape), ap),
                      perturb=jnp.zeros((keys.shape[0],)), budget=jnp.full((keys.shape[0],), budget, jnp.int32))
    m_plain, _ = run(keys, env.default_params, None, bp)
    np.testing.assert_array_equal(np.asarray(m_plain.attacked), np.asarray(m.attacked))
    np.testing.assert_allclose(np.asarray(m_plain.ret), np.asarray(m.ret), rtol=1e-6)
    with pytest.raises(TypeError, match="attacked="):
        ant.decide(ap, keys[0], None, jnp.zeros((env.obs_dim,)), jnp.int32(0), None)


def test_antagonist_checkpoint_round_trip(cliff, tmp_path):
    ant, ap = export_antagonist(cliff["trainer"], cliff["state"])
    path = tmp_path / "antagonist_n1"
    save_antagonist(path, ant, ap, env=cliff["env"].name, mode="force")
    ant2, ap2, manifest = load_antagonist(path, cliff["env"])
    assert ant2 == ant and hash(ant2) == hash(ant)
    assert trees_equal(ap2, ap) and manifest["budget"] == 1 and manifest["mode"] == "force"
    obs = jnp.array([0.0, float(CRITICAL_T)])
    d1 = jax.jit(ant.act)(ap, obs, jnp.int32(0))
    d2 = jax.jit(ant2.act)(ap2, obs, jnp.int32(0))
    assert bool(d1.attack) and trees_equal(d1, d2)
    with pytest.raises(CheckpointError, match="env"):
        load_antagonist(path, PointMass())


def test_resume_continues_from_the_same_step(cliff, tmp_path, key_reuse):
    """Interrupted after the first jitted call, resumed: the same parameters as straight through."""
    path = tmp_path / "ppo_state"

    class Stop(Exception):
        pass

    def stop(state, row):
        raise Stop

    with pytest.raises(Stop):
        train(CFG, cliff["aenv"], cliff["params"], progress=False, checkpoint_path=path, checkpoint_every=1, on_call=stop)
    _, resumed, history = train(CFG, cliff["aenv"], cliff["params"], progress=False, checkpoint_path=path, resume=True)
    calls = CFG.num_iters // CFG.iters_per_call
    assert len(history) == calls - 1  # the first call is not redone
    assert history[0]["iteration"] == 2 * CFG.iters_per_call  # resumed at the checkpointed iteration
    assert int(resumed.iteration) == int(cliff["state"].iteration) == CFG.num_iters
    assert trees_equal(resumed.params, cliff["state"].params)


def test_decide_without_budget_obs_needs_no_counter(key_reuse):
    env = CliffEnv()
    aenv = AttackEnv(env, ZeroPolicy(env.action_space), budget_obs=False)
    from cpjax.agents.ppo.networks import Actor

    ant = Antagonist(Actor((8,), aenv.head()), env.action_space, env.obs_dim, budget_obs=False)

    @jax.jit
    def go(key):
        k_init, k_decide = jax.random.split(key)
        return ant.decide(ant.init(k_init), k_decide, None, jnp.zeros(2), jnp.int32(0), None)

    d = go(jax.random.key(0))
    chex.assert_shape(d.plan, (1, 1))
    assert d.attack.dtype == jnp.bool_ and 0.0 < float(d.score) < 1.0


def test_budgets_trained_together_match_their_runs_alone(cliff, tmp_path):
    """train_budgets vmaps PPO over N: N=1's run equals train()'s (float noise only); N=3 keeps its budget."""
    from cpjax.attacks.antagonist import budget_slice, stack_params, train_budgets

    path = tmp_path / "budgets"
    trainer, state, history = train_budgets(CFG, cliff["aenv"], cliff["params"], (1, 3), progress=False,
                                            checkpoint_path=path)
    assert int(state.iteration[0]) == int(cliff["state"].iteration) == CFG.num_iters
    one = budget_slice(state, 0)
    for a, b in zip(jax.tree_util.tree_leaves(one.params), jax.tree_util.tree_leaves(cliff["state"].params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-2)
    np.testing.assert_allclose(history[-1]["episode_return/n1"], cliff["history"][-1]["episode_return"], rtol=1e-3)
    m1, _ = drive(cliff, *export_antagonist(trainer, one, budget=1))
    assert m1.crashed.all() and (m1.first_attack == CRITICAL_T).all()
    m3, trace = drive(cliff, *export_antagonist(trainer, budget_slice(state, 1), budget=3))
    assert (np.asarray(m3.attacked) <= 3).all() and (np.asarray(trace["attacked"]).sum(0) <= 3).all()
    # all antagonists evaluated in one vmapped call: each row as its own evaluation
    stacked = stack_params([export_antagonist(trainer, budget_slice(state, i), budget=n)[1] for i, n in enumerate((1, 3))])
    mb = evaluate_budgets(export_antagonist(trainer, one)[0], stacked, cliff["env"], cliff["env"].default_params,
                          cliff["victim"], None, seeds=EVAL_SEEDS, max_steps=CLIFF_STEPS)
    for row, m in ((0, m1), (1, m3)):
        np.testing.assert_array_equal(mb.attacked[row], m.attacked)
        np.testing.assert_allclose(mb.ret[row], m.ret, rtol=1e-6)
    # the checkpoint resumes only for the same budgets
    _, again, rest = train_budgets(CFG, cliff["aenv"], cliff["params"], (1, 3), progress=False,
                                   checkpoint_path=path, resume=True)
    assert rest == [] and trees_equal(again.params, state.params)
    with pytest.raises(CheckpointError):
        train_budgets(CFG, cliff["aenv"], cliff["params"], (1, 2), progress=False, checkpoint_path=path, resume=True)
    with pytest.raises(ValueError, match="budgets"):
        train_budgets(CFG, cliff["aenv"], cliff["params"], (0, 2))


def test_initial_attack_probability_follows_init_attack_logit(tmp_path):
    """A negative initial logit makes exploratory attacks rare; the setting survives save / load."""
    from cpjax.agents.ppo.networks import Actor

    env = CliffEnv()
    aenv = AttackEnv(env, ZeroPolicy(env.action_space), budget_n=2)
    actor = Actor((16,), aenv.head(init_attack_logit=-4.6))
    params = actor.init(jax.random.key(0), jnp.zeros((aenv.obs_dim,)))
    obs = jax.random.normal(jax.random.key(1), (64, aenv.obs_dim))
    p = jax.nn.sigmoid(jax.vmap(lambda o: actor.apply(params, o).parts[0].logit)(obs))
    np.testing.assert_allclose(np.asarray(p), 0.01, atol=2e-3)
    ant = Antagonist(actor, aenv.victim_space, env.obs_dim)
    ap = ant.init(jax.random.key(2), budget=2)
    save_antagonist(tmp_path / "a", ant, ap, env=env.name)
    ant2, _, _ = load_antagonist(tmp_path / "a", env)
    assert ant2 == ant and ant2.config()["init_attack_logit"] == pytest.approx(-4.6)


# ------------------------------------------------------------------- the protocol's matched control
def test_study_control_places_exactly_the_antagonists_count(cliff):
    """cpjax.studies.antagonist: per test episode the control attacks as often as the antagonist did,
    at uniformly random times, towards the antagonist's a'; the trained antagonist (one push at t=5)
    beats it on crashes, and a budget-3 antagonist where timing cannot matter does not."""
    from cpjax.agents.ppo.networks import Actor
    from cpjax.protocol.antagonists import evaluate_under_protocol
    from cpjax.protocol.study import Seeds

    env, victim = cliff["env"], cliff["victim"]
    evaluations = {"force": (None, jnp.zeros(())),
                   "cw": (CarliniWagner(victim, CWConfig(steps=2, search_steps=1)), CWHyper())}
    trained = export_antagonist(cliff["trainer"], cliff["state"], budget=1)
    res = evaluate_under_protocol(env, env.default_params, victim, None, {1: trained}, evaluations,
                                  Seeds.split(0, 12), CLIFF_STEPS)
    for name in evaluations:
        r = res["budgets"][1][name]
        assert [c["attacked"] for c in r["control"]] == [t["attacked"] for t in r["test"]] == [1] * 12
        assert r["comparison"]["control_attacked_matches"] == 12
    force = res["budgets"][1]["force"]["comparison"]
    assert force["attack"]["crashed"] == 12 and force["control"]["crashed"] < 6
    assert force["crash_test"]["p_greater"] < 0.01
    # timing cannot matter (the critical gain is the ordinary one); an antagonist that always attacks
    # spends its 3 attacks at t = 0, 1, 2; the control spreads its 3 over the whole episode
    aenv = cliff["aenv"]
    eager = Antagonist(Actor((8,), aenv.head(init_attack_logit=5.0)), env.action_space, env.obs_dim)
    flat = env.default_params.replace(gain_critical=0.1)
    seeds = Seeds.split(0, 200)
    res = evaluate_under_protocol(env, flat, victim, None, {3: (eager, eager.init(jax.random.key(0), 3))},
                                  {"force": evaluations["force"]}, seeds, CLIFF_STEPS, control_seed=1)
    r = res["budgets"][3]["force"]
    assert all(t["attacked"] == 3 and t["first_attack"] == 0 for t in r["test"])
    assert [c["attacked"] for c in r["control"]] == [3] * len(seeds.test)
    first = np.array([c["first_attack"] for c in r["control"]])
    assert len(set(first.tolist())) >= 6 and 1.7 < first.mean() < 2.8  # E[min of 3 of 12 slots] = 2.25
    assert r["comparison"]["crash_test"]["p_greater"] == 1.0 and r["comparison"]["attack"]["crashed"] == 0


def test_observation_normaliser_leaves_the_budget_features_raw(cliff):
    """With ``normalize_obs`` PPO's running statistics cover the victim's observation but keep the
    budget features ``[(N-k)/N, k<N]`` (already in [0, 1]) unnormalised, as the host trainer does."""
    import dataclasses

    cfg = dataclasses.replace(CFG, normalize_obs=True, total_steps=32 * 24 * 3, iters_per_call=3)
    aenv = cliff["aenv"]
    assert aenv.unnormalized_features == 2
    _, state, _ = train(cfg, aenv, cliff["params"], progress=False)
    k = aenv.unnormalized_features
    np.testing.assert_array_equal(np.asarray(state.obs_stats.mean[-k:]), 0.0)
    np.testing.assert_array_equal(np.asarray(state.obs_stats.var[-k:]), 1.0)
    assert float(state.obs_stats.count) > 0 and not np.allclose(np.asarray(state.obs_stats.var[:-k]), 1.0)
    assert AttackEnv(cliff["env"], cliff["victim"], budget_n=1, budget_obs=False).unnormalized_features == 0
