"""Distributions, GAE and the jitted PPO trainer on toy envs."""

import dataclasses
import math

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.agents.distributions import Bernoulli, Categorical, DiagGaussian, Joint
from cpjax.agents.networks import NetworkPolicy
from cpjax.agents.ppo.losses import gae
from cpjax.agents.ppo.networks import BernoulliHead, CategoricalHead, JointHead
from cpjax.agents.ppo.train import (
    PPOConfig,
    export_policy,
    load_checkpoint,
    make_train,
    save_checkpoint,
    train,
)
from cpjax.checkpoint import CheckpointError
from cpjax.envs.toy import Chain, ChainParams, PointMass
from cpjax.types import DiscreteSpace



@pytest.fixture(scope="module", autouse=True)
def _check_key_reuse():
    """Keys are split, never reused: checked for this module only (not a global switch)."""
    with jax.debug_key_reuse(True):
        yield


def trees_equal(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


# --------------------------------------------------------------------------------- distributions
def test_categorical_closed_forms():
    logits = jnp.array([[1.0, -0.5, 2.0], [0.0, 0.0, 0.0]])
    d = Categorical(logits)
    p = np.exp(np.asarray(logits)) / np.exp(np.asarray(logits)).sum(-1, keepdims=True)
    x = jnp.array([2, 1])
    np.testing.assert_allclose(d.log_prob(x), np.log(p[[0, 1], [2, 1]]), rtol=1e-6)
    np.testing.assert_allclose(d.entropy(), -(p * np.log(p)).sum(-1), rtol=1e-6)
    np.testing.assert_allclose(d.entropy()[1], math.log(3), rtol=1e-6)
    np.testing.assert_array_equal(d.mode(), [2, 0])
    s = d.sample(jax.random.key(0))
    assert s.shape == (2,) and s.dtype == jnp.int32
    many = Categorical(jnp.broadcast_to(logits[0], (20000, 3))).sample(jax.random.key(1))
    freq = np.bincount(np.asarray(many), minlength=3) / 20000
    np.testing.assert_allclose(freq, p[0], atol=0.02)


def test_diag_gaussian_closed_forms_and_sampling():
    mean, log_std = jnp.array([0.5, -1.0]), jnp.array([0.1, -0.7])
    d = DiagGaussian(mean, log_std)
    u = jnp.array([0.2, 0.3])
    std = np.exp(np.asarray(log_std))
    ref = np.sum(-0.5 * ((np.asarray(u) - np.asarray(mean)) / std) ** 2 - np.log(std * np.sqrt(2 * np.pi)))
    np.testing.assert_allclose(d.log_prob(u), ref, rtol=1e-6)
    np.testing.assert_allclose(d.entropy(), np.sum(0.5 * np.log(2 * np.pi * np.e * std**2)), rtol=1e-6)
    batch = DiagGaussian(jnp.broadcast_to(mean, (20000, 2)), log_std)
    s = batch.sample(jax.random.key(0))
    assert s.shape == (20000, 2) and batch.log_prob(s).shape == (20000,)
    np.testing.assert_allclose(s.mean(0), mean, atol=0.03)
    np.testing.assert_allclose(s.std(0), std, rtol=0.03)
    np.testing.assert_array_equal(d.mode(), mean)


def test_diag_gaussian_squashing_and_jacobian():
    d = DiagGaussian(jnp.zeros(2), jnp.zeros(2), squash="tanh", low=-2.0, high=4.0)
    u = jnp.array([0.3, -1.7])
    np.testing.assert_allclose(d.postprocess(u), 1.0 + 3.0 * np.tanh(np.asarray(u)), rtol=1e-6)
    jac = jax.jacfwd(d.postprocess)(u)
    np.testing.assert_allclose(d.log_det_jacobian(u), np.log(np.abs(np.diag(jac))).sum(), atol=1e-5)
    a = d.postprocess(jnp.array([50.0, -50.0]))
    assert float(a[0]) <= 4.0 and float(a[1]) >= -2.0
    assert np.isfinite(d.log_det_jacobian(jnp.array([50.0, -50.0])))
    clip = DiagGaussian(jnp.zeros(1), jnp.zeros(1), squash="clip", low=-1.0, high=1.0)
    np.testing.assert_array_equal(clip.postprocess(jnp.array([3.0])), [1.0])
    assert float(clip.log_det_jacobian(jnp.array([3.0]))) == 0.0


def test_bernoulli_closed_forms():
    d = Bernoulli(jnp.array([0.3, -2.0]))
    p = 1 / (1 + np.exp(-np.array([0.3, -2.0])))
    np.testing.assert_allclose(d.log_prob(jnp.array([True, False])), np.log([p[0], 1 - p[1]]), rtol=1e-6)
    np.testing.assert_allclose(d.entropy(), -(p * np.log(p) + (1 - p) * np.log(1 - p)), rtol=1e-6)
    np.testing.assert_array_equal(d.mode(), [True, False])
    s = Bernoulli(jnp.full((20000,), 0.3)).sample(jax.random.key(0))
    assert s.dtype == bool
    np.testing.assert_allclose(s.mean(), p[0], atol=0.02)


def test_joint_is_a_product():
    bern, gauss, cat = Bernoulli(jnp.array(0.4)), DiagGaussian(jnp.array([0.1]), jnp.array([-0.2]), "tanh"), Categorical(jnp.array([0.0, 1.0]))
    j = Joint((bern, gauss, cat))
    x = j.sample(jax.random.key(0))
    assert isinstance(x, tuple) and len(x) == 3
    np.testing.assert_allclose(j.log_prob(x), bern.log_prob(x[0]) + gauss.log_prob(x[1]) + cat.log_prob(x[2]), rtol=1e-6)
    np.testing.assert_allclose(j.entropy(), bern.entropy() + gauss.entropy() + cat.entropy(), rtol=1e-6)
    m = j.mode()
    assert bool(m[0]) is True and int(m[2]) == 1  # logit 0.4 > 0
    act = j.postprocess(x)
    np.testing.assert_allclose(act[1], np.tanh(np.asarray(x[1])), rtol=1e-6)
    # a pytree: distributions come out of jit and vmap
    f = jax.jit(jax.vmap(lambda l: Joint((Bernoulli(l), Categorical(jnp.stack([l, -l]))))))
    out = f(jnp.array([0.1, 0.2, 0.3]))
    assert out.parts[1].logits.shape == (3, 2) and out.log_prob((jnp.ones(3, bool), jnp.zeros(3, jnp.int32))).shape == (3,)


# ------------------------------------------------------------------------------------------- GAE
def test_gae_matches_reference_with_truncation_bootstrap():
    rng = np.random.default_rng(0)
    T = 9
    r, v, nv = rng.normal(size=T), rng.normal(size=T), rng.normal(size=T)
    done = np.zeros(T, bool)
    term = np.zeros(T, bool)
    done[[2, 6]] = True
    term[2] = True  # a real termination; step 6 is a truncation (bootstraps from nv[6])
    gamma, lam = 0.9, 0.8
    adv_ref, acc = np.zeros(T), 0.0
    for t in reversed(range(T)):
        delta = r[t] + gamma * (0.0 if term[t] else nv[t]) - v[t]
        acc = delta + gamma * lam * (0.0 if done[t] else acc)
        adv_ref[t] = acc
    adv, target = gae(jnp.array(r), jnp.array(v), jnp.array(nv), jnp.array(term), jnp.array(done), gamma, lam)
    np.testing.assert_allclose(adv, adv_ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(target, adv_ref + v, rtol=1e-5, atol=1e-6)


# -------------------------------------------------------------------------------------- trainers
CHAIN_CFG = PPOConfig(
    num_envs=16, rollout_len=32, epochs=4, minibatches=4, lr=3e-3, ent_coef=0.01,
    actor_hidden=(32,), critic_hidden=(32,), eval_envs=8, eval_steps=30, total_steps=5 * 16 * 32,
)
PM_CFG = PPOConfig(
    num_envs=16, rollout_len=50, epochs=4, minibatches=4, lr=3e-3, gamma=0.95,
    actor_hidden=(32,), critic_hidden=(32,), normalize_obs=True, iters_per_call=5,
    eval_envs=32, eval_steps=50,
)


@pytest.fixture(scope="module")
def chain_trainer():
    return make_train(CHAIN_CFG, Chain(n=8))


@pytest.fixture(scope="module")
def pm_run():
    """PointMass trainer, its initial state, and the state after 30 iterations (6 calls)."""
    tr = make_train(PM_CFG, PointMass())
    s0 = tr.init(jax.random.key(0))
    s = s0
    for _ in range(6):
        s, _ = tr.update(s)
    return tr, s0, s


def evaluate(tr, state, seed=123):
    return float(tr.evaluate(state, jax.random.key(seed))["return_mean"])


@pytest.mark.parametrize("seed", [0, 1, 2])  # an outcome of training on every seed, not of one lucky seed
def test_ppo_learns_discrete_chain(chain_trainer, seed):
    tr = chain_trainer
    s = tr.init(jax.random.key(seed))
    before = evaluate(tr, s)
    returns = []
    for _ in range(15):
        s, m = tr.update(s)
        returns.append(float(m["episode_return"][-1]))
    after = evaluate(tr, s)
    assert before < 0.0  # the initial deterministic policy never reaches the goal
    assert after > 0.9, (before, after)  # optimal is 0.94
    assert returns[-1] > 0.8
    assert tr.fns.update._cache_size() == 1  # no retrace across calls
    tr.fns.update(s, ChainParams(step_cost=0.05, max_steps=30))  # env params are traced too
    assert tr.fns.update._cache_size() == 1


def test_ppo_learns_continuous_point_mass_with_obs_norm(pm_run):
    tr, s0, s = pm_run
    before, after = evaluate(tr, s0), evaluate(tr, s)
    assert after > 0.4 * before, (before, after)  # e.g. -17 -> -3: returns are negative costs
    assert after > -8.0, (before, after)
    assert float(s.obs_stats.count) == 30 * PM_CFG.steps_per_iter


@pytest.mark.parametrize("seed", [1, 2])
def test_ppo_learns_point_mass_on_other_seeds(pm_run, seed):
    """The outcome above is the trainer's, not seed 0's: the same compiled update from other seeds."""
    tr, _, _ = pm_run
    s0 = tr.init(jax.random.key(seed))
    s = s0
    for _ in range(6):
        s, _ = tr.update(s)
    before, after = evaluate(tr, s0, seed=100 + seed), evaluate(tr, s, seed=100 + seed)
    assert after > 0.4 * before and after > -8.0, (before, after)


def test_ppo_same_seed_same_params_different_seed_different(chain_trainer):
    tr = chain_trainer

    def run(seed, n=3):
        s = tr.init(jax.random.key(seed))
        for _ in range(n):
            s, _ = tr.update(s)
        return s

    # the seed is not part of the compiled functions: a trainer for another seed shares them
    assert make_train(dataclasses.replace(CHAIN_CFG, seed=5), Chain(n=8)).fns is tr.fns
    a, b, c = run(0), run(0), run(1)
    assert trees_equal(a.params, b.params) and trees_equal(a.opt_state, b.opt_state)
    assert not trees_equal(a.params, c.params)


def test_ppo_checkpoint_resume_is_identical(chain_trainer, tmp_path):
    tr = chain_trainer
    straight = tr.init(jax.random.key(7))
    for _ in range(4):
        straight, _ = tr.update(straight)
    half = tr.init(jax.random.key(7))
    for _ in range(2):
        half, _ = tr.update(half)
    path = tmp_path / "ppo_chain"
    save_checkpoint(path, tr, half)
    resumed = load_checkpoint(path, tr)
    assert int(resumed.iteration) == 2 and trees_equal(jax.random.key_data(resumed.key), jax.random.key_data(half.key))
    for _ in range(2):
        resumed, _ = tr.update(resumed)
    assert trees_equal(resumed.params, straight.params)
    assert trees_equal(resumed.env_state, straight.env_state)
    assert int(resumed.iteration) == 4
    # a trainer with a different network refuses the checkpoint, naming the field
    other = make_train(dataclasses.replace(CHAIN_CFG, actor_hidden=(16,)), Chain(n=8))
    with pytest.raises(CheckpointError, match="actor_hidden"):
        load_checkpoint(path, other)


def test_train_loop_resume_after_interruption_matches_uninterrupted(tmp_path):
    cfg = CHAIN_CFG  # 5 iterations; the same config as the fixture, so no recompilation
    assert cfg.num_iters == 5
    path = tmp_path / "loop"

    class Stop(Exception):
        pass

    def stop_at_3(state, row):
        if row["iteration"] == 3:
            raise Stop

    with pytest.raises(Stop):
        train(cfg, Chain(n=8), progress=False, checkpoint_path=path, checkpoint_every=1,
              on_call=stop_at_3)
    tr, resumed, hist = train(cfg, Chain(n=8), progress=False, checkpoint_path=path, resume=True)
    assert [h["iteration"] for h in hist] == [4, 5]
    assert [h["env_steps"] for h in hist] == [4 * cfg.steps_per_iter, 5 * cfg.steps_per_iter]
    _, ref, hist = train(cfg, Chain(n=8), progress=False)
    assert [h["iteration"] for h in hist] == [1, 2, 3, 4, 5]
    assert trees_equal(resumed.params, ref.params)
    assert tr.fns.update._cache_size() == 1  # all train() calls shared one compilation


def test_export_discrete_policy_outputs_logits(chain_trainer):
    tr = chain_trainer
    s = tr.init(jax.random.key(0))
    s, _ = tr.update(s)
    policy, params = export_policy(tr, s)
    assert isinstance(policy, NetworkPolicy) and isinstance(policy.action_space, DiscreteSpace)
    obs = jax.vmap(lambda i: jax.nn.one_hot(i, 8))(jnp.arange(8))
    logits = jax.vmap(lambda o: policy.output(params, o))(obs)
    ref = tr.networks.actor.apply(s.params["actor"], obs).logits
    np.testing.assert_allclose(logits, ref, rtol=1e-6)
    np.testing.assert_array_equal(jax.vmap(lambda o: policy.act(params, o))(obs), jnp.argmax(ref, -1))
    hash(policy)


def test_export_continuous_policy_folds_obs_normalisation(pm_run):
    tr, _, s = pm_run
    policy, params = export_policy(tr, s)
    assert set(params) == {"params", "obs_norm"}
    raw = jax.random.normal(jax.random.key(3), (64, 2))
    out = jax.vmap(lambda o: policy.output(params, o))(raw)
    normed = (raw - s.obs_stats.mean) / s.obs_stats.std
    dist = tr.networks.actor.apply(s.params["actor"], normed)
    np.testing.assert_allclose(out, dist.postprocess(dist.mode()), rtol=1e-5, atol=1e-6)
    assert float(jnp.abs(out).max()) <= 1.0
    # gradients flow to the RAW observation (what an observation attack perturbs)
    f = jax.jit(lambda o: policy.output(params, o)[0])
    g = jax.jit(jax.grad(f))(raw[0])
    eps = 1e-3
    fd = [(f(raw[0].at[i].add(eps)) - f(raw[0].at[i].add(-eps))) / (2 * eps) for i in range(2)]
    np.testing.assert_allclose(g, fd, rtol=2e-2, atol=1e-4)
    assert float(jnp.abs(g).sum()) > 0


# ------------------------------------------------------------------------------- joint heads
@flax.struct.dataclass
class _BanditState:
    t: jax.Array


@dataclasses.dataclass(frozen=True)
class AttackBandit:
    """One-step env with the antagonist's action shape ``(attack: bool, target: int)``.

    Reward ``attack * ([target == 1] - 0.5)``: the best is to attack with target 1 (0.5); a
    uniform policy scores 0.
    """

    name: str = "attack_bandit"
    obs_dim: int = 1
    action_space: DiscreteSpace = DiscreteSpace(2)  # the target part; the flag is extra

    @property
    def default_params(self):
        return None

    def reset(self, key, params):
        return jnp.ones(1), _BanditState(jnp.zeros((), jnp.int32))

    def step(self, key, state, action, params):
        attack, target = action
        r = attack.astype(jnp.float32) * ((target == 1).astype(jnp.float32) - 0.5)
        return jnp.ones(1), _BanditState(state.t + 1), r, jnp.bool_(True), {}

    def observe(self, state, params):
        return jnp.ones(1)


def test_joint_head_trains_with_unchanged_ppo():
    cfg = PPOConfig(num_envs=8, rollout_len=8, epochs=2, minibatches=2, lr=1e-2,
                    actor_hidden=(8,), critic_hidden=(8,), iters_per_call=10, eval_envs=4, eval_steps=2)
    head = JointHead((BernoulliHead(), CategoricalHead(2)))
    tr = make_train(cfg, AttackBandit(), head=head)
    s = tr.init(jax.random.key(0))
    s, m = tr.update(s)
    s, m = tr.update(s)
    assert float(m["episode_return"][-1]) > 0.3, m["episode_return"]
    dist = tr.networks.actor.apply(s.params["actor"], jnp.ones(1))
    assert isinstance(dist, Joint) and float(dist.parts[0].prob) > 0.8
    with pytest.raises(TypeError, match="Joint"):
        export_policy(tr, s)
