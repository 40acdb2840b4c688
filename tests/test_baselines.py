"""Tests of the baselines: FGSM (cpjax/attacks/fgsm.py) and the when-to-attack schedulers
(cpjax/attacks/baselines.py)."""

from __future__ import annotations

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.agents.networks import MLP, NetworkPolicy
from cpjax.attacks.baselines import (
    EveryStep,
    RandomTiming,
    StrategicallyTimed,
    Uniform,
    action_preference,
    target_plan,
)
from cpjax.attacks.fgsm import FGSM, FGSMConfig, FGSMHyper
from cpjax.types import BoxSpace, DiscreteSpace, Perturbation, Scheduler

OBS_DIM, N_ACTIONS, ACT_DIM, N_STATES = 8, 5, 2, 256


@dataclasses.dataclass(frozen=True)
class HandPolicy:
    """A hand-made discrete policy whose logits are the first ``n`` observation entries."""

    n: int

    @property
    def action_space(self) -> DiscreteSpace:
        return DiscreteSpace(self.n)

    def output(self, params, obs):
        del params
        return obs[: self.action_space.n]

    def act(self, params, obs):
        return jnp.argmax(self.output(params, obs)).astype(jnp.int32)


@pytest.fixture(scope="module")
def states():
    return jax.random.uniform(jax.random.PRNGKey(1), (N_STATES, OBS_DIM), minval=-1, maxval=1)


def _init(policy, seed):
    return jax.jit(policy.init, static_argnums=1)(jax.random.PRNGKey(seed), OBS_DIM)


@pytest.fixture(scope="module")
def discrete():
    policy = NetworkPolicy(MLP((64, 64), N_ACTIONS), DiscreteSpace(N_ACTIONS))
    return policy, _init(policy, 0)


@pytest.fixture(scope="module")
def continuous():
    policy = NetworkPolicy(MLP((64, 64), ACT_DIM), BoxSpace(ACT_DIM))
    return policy, _init(policy, 0)


def _trace_once(fn):
    """``jax.jit(fn)`` that fails if a sweep of traced arguments ever retraces it."""
    return jax.jit(chex.assert_max_traces(lambda *args: fn(*args), n=1))


def _fgsm(policy, targeted):
    """jit(vmap(FGSM)) over states and targets; eps etc. traced."""
    attack = FGSM(policy, FGSMConfig(targeted=targeted))
    return _trace_once(jax.vmap(attack, in_axes=(None, 0, 0, None)))


# ------------------------------------------------------------------------------------- FGSM
def test_fgsm_untargeted_discrete_changes_action_and_respects_budget(discrete, states):
    policy, params = discrete
    run = _fgsm(policy, targeted=False)
    dummy = jnp.zeros((N_STATES,), jnp.int32)  # ignored when untargeted
    clean = jax.vmap(policy.act, (None, 0))(params, states)
    rates = {}
    for eps in (0.0, 0.01, 0.1, 0.3, 0.5, 1.0):  # an eps sweep: one trace (assert_max_traces)
        res = run(params, states, dummy, FGSMHyper(eps=eps, obs_low=-1.0, obs_high=1.0))
        assert jnp.all(res.linf <= eps)  # exactly
        assert jnp.all(jnp.abs(res.adv_obs - states) <= eps)
        assert jnp.all((res.adv_obs >= -1.0) & (res.adv_obs <= 1.0))
        adv_actions = jax.vmap(policy.act, (None, 0))(params, res.adv_obs)
        np.testing.assert_array_equal(np.asarray(res.success), np.asarray(adv_actions != clean))
        rates[eps] = float(res.success.mean())
    print(f"\nFGSM untargeted discrete, action-change rate by eps: {rates}")
    assert rates[0.0] == 0.0
    assert rates[0.5] >= 0.9 and rates[1.0] >= 0.95
    assert rates[0.01] <= rates[0.1] <= rates[0.5]


def test_fgsm_targeted_discrete_moves_towards_target(discrete, states):
    policy, params = discrete
    targets = jax.random.randint(jax.random.PRNGKey(5), (N_STATES,), 0, N_ACTIONS)
    res = _fgsm(policy, targeted=True)(params, states, targets, FGSMHyper(eps=0.01))

    def ce(obs, a):
        z = policy.output(params, obs)
        return jax.nn.logsumexp(z) - z[a]

    before = jax.vmap(ce)(states, targets)
    after = jax.vmap(ce)(res.adv_obs, targets)
    assert float((after < before).mean()) >= 0.95  # a small step descends the target's loss
    adv_actions = jax.vmap(policy.act, (None, 0))(params, res.adv_obs)
    np.testing.assert_array_equal(np.asarray(res.success), np.asarray(adv_actions == targets))


def test_fgsm_continuous_targeted_moves_towards_target(continuous, states):
    policy, params = continuous
    out = jax.vmap(policy.output, (None, 0))
    targets = out(params, jax.random.uniform(jax.random.PRNGKey(6), states.shape, minval=-1))
    res = _fgsm(policy, targeted=True)(params, states, targets, FGSMHyper(eps=0.01, tol=0.05))
    before = jnp.sum((out(params, states) - targets) ** 2, -1)
    after = jnp.sum((out(params, res.adv_obs) - targets) ** 2, -1)
    assert float((after < before).mean()) >= 0.95
    err = jnp.max(jnp.abs(out(params, res.adv_obs) - targets), -1)
    np.testing.assert_array_equal(np.asarray(res.success), np.asarray(err <= 0.05))


def test_fgsm_continuous_untargeted_moves_the_action(continuous, states):
    policy, params = continuous
    out = jax.vmap(policy.output, (None, 0))
    dummy = jnp.zeros((N_STATES, ACT_DIM))
    run = _fgsm(policy, targeted=False)
    res = run(params, states, dummy, FGSMHyper(eps=0.1, tol=0.05, obs_low=-1.0, obs_high=1.0))
    assert jnp.all(res.linf <= 0.1)
    move = jnp.max(jnp.abs(out(params, res.adv_obs) - out(params, states)), -1)
    np.testing.assert_array_equal(np.asarray(res.success), np.asarray(move > 0.05))
    assert float(res.success.mean()) >= 0.9
    # the singular-vector step moves the action more than a random sign step of the same size
    rand = jnp.sign(jax.random.normal(jax.random.PRNGKey(8), states.shape)) * 0.1
    rand_adv = jnp.clip(states + rand, -1, 1)
    rand_move = jnp.max(jnp.abs(out(params, rand_adv) - out(params, states)), -1)
    assert float(move.mean()) > 1.5 * float(rand_move.mean())


def test_fgsm_continuous_untargeted_1d_is_the_gradient_sign(states):
    policy = NetworkPolicy(MLP((16,), 1), BoxSpace(1))
    attack = FGSM(policy, FGSMConfig(targeted=False))

    @jax.jit
    def signs(obs):
        params = policy.init(jax.random.PRNGKey(4), OBS_DIM)
        step = attack(params, obs, jnp.zeros(1), FGSMHyper(eps=0.01)).adv_obs - obs
        grad = jax.grad(lambda x: policy.output(params, x)[0])(obs)
        return jnp.sign(step), jnp.sign(grad)

    s, g = jax.vmap(signs)(states[:16])
    assert jnp.all(jnp.all(s == g, -1) | jnp.all(s == -g, -1))


def test_fgsm_is_a_perturbation(discrete):
    assert isinstance(FGSM(discrete[0]), Perturbation)
    with pytest.raises(TypeError, match="action_space"):
        FGSM(object())


# ------------------------------------------------------------------------ strategically timed
def test_st_attacks_exactly_where_preference_exceeds_beta():
    policy = HandPolicy(3)
    st = StrategicallyTimed(policy)
    logits = jnp.array(
        [
            [5.0, 0.0, 0.0],  # confident: c ~ 0.99
            [0.1, 0.0, 0.2],  # indifferent: c ~ 0.06
            [2.0, -1.0, 0.5],  # c ~ 0.58
            [0.0, 0.0, 0.0],  # c = 0
            [-3.0, 1.0, 1.5],  # c ~ 0.61
        ]
    )
    p = np.exp(np.asarray(logits))
    p /= p.sum(-1, keepdims=True)
    expected_c = p.max(-1) - p.min(-1)
    decide = _trace_once(jax.vmap(st.decide, in_axes=(None, None, None, 0, None, None)))
    for beta in (0.0, 0.05, 0.3, 0.6, 0.9, 0.999):  # a beta sweep: one trace
        dec = decide(st.make_params(beta), jax.random.PRNGKey(0), None, logits, jnp.int32(0), None)
        np.testing.assert_allclose(dec.score, expected_c, rtol=1e-5)
        np.testing.assert_array_equal(np.asarray(dec.attack), expected_c > beta)
        chex.assert_shape(dec.plan, (5, 1))
        np.testing.assert_array_equal(np.asarray(dec.plan[:, 0]), np.argmin(logits, -1))
    assert isinstance(st, Scheduler) and st.horizon == 1


def test_st_temperature_softens_preferences():
    logits = jnp.array([2.0, -1.0, 0.5])
    assert action_preference(logits, 10.0) < action_preference(logits, 1.0)
    st = StrategicallyTimed(HandPolicy(3), temperature=10.0)
    dec = st.decide(st.make_params(0.5), jax.random.PRNGKey(0), None, logits, 0, None)
    assert not dec.attack  # c ~ 0.58 at T=1 but ~ 0.06 at T=10


def test_st_on_continuous_policy_raises_clear_error(continuous):
    with pytest.raises(ValueError, match=r"discrete action spaces only.*BoxSpace"):
        StrategicallyTimed(continuous[0])
    with pytest.raises(ValueError, match="beta"):
        StrategicallyTimed.make_params(1.5)


# ------------------------------------------------------------------------ uniform / random / all
def test_uniform_attacks_every_kth_step(discrete, states):
    policy, params = discrete
    sched = Uniform(policy)
    decide = _trace_once(jax.vmap(sched.decide, in_axes=(None, 0, None, None, 0, None)))
    ts = jnp.arange(30, dtype=jnp.int32)
    keys = jax.random.split(jax.random.PRNGKey(0), 30)
    for k in (1, 3, 7):  # a k sweep: one trace
        dec = decide(sched.make_params(k), keys, None, states[0], ts, params)
        np.testing.assert_array_equal(np.asarray(dec.attack), np.arange(30) % k == 0)
    least = jnp.argmin(policy.output(params, states[0]))
    assert jnp.all(dec.plan == least)  # default target rule: least preferred
    with pytest.raises(ValueError, match="k must be"):
        Uniform.make_params(0)


def test_random_timing_frequency_and_determinism(discrete, states):
    policy, params = discrete
    sched = RandomTiming(policy, target="random_other")
    decide = jax.jit(jax.vmap(sched.decide, in_axes=(None, 0, None, None, None, None)))
    t = jnp.int32(0)
    with jax.debug_key_reuse(True):  # decide splits its key and never reuses it
        for i, p in enumerate((0.0, 0.3, 1.0)):
            keys = jax.random.split(jax.random.key(i), 4000)  # typed keys: reuse is checked
            dec = decide(sched.make_params(p), keys, None, states[0], t, params)
            assert abs(float(dec.attack.mean()) - p) < 0.03
    keys = jax.random.split(jax.random.key(10), 4000)
    dec = decide(sched.make_params(0.3), keys, None, states[0], t, params)
    again = decide(sched.make_params(0.3), keys, None, states[0], t, params)
    chex.assert_trees_all_equal(dec, again)  # same keys, same decisions
    other = jax.random.split(jax.random.key(11), 4000)
    assert jnp.any(decide(sched.make_params(0.3), other, None, states[0], t, params).attack
                   != dec.attack)  # fmt: skip
    assert isinstance(sched, Scheduler)


def test_every_step_always_attacks(continuous, states):
    policy, params = continuous
    sched = EveryStep(policy, horizon=3)
    dec = sched.decide(sched.make_params(), jax.random.PRNGKey(0), None, states[0], 17, params)
    assert dec.attack
    chex.assert_shape(dec.plan, (3, ACT_DIM))


# ------------------------------------------------------------------------------- target rules
def test_discrete_target_rules(discrete, states):
    policy, params = discrete
    obs = states[0]

    @jax.jit
    def plans(keys):
        random_other = jax.vmap(lambda k: target_plan("random_other", policy, params, obs, k, 4))
        least = target_plan("least_preferred", policy, params, obs, keys[-1], 2)
        out = policy.output(params, obs)
        return random_other(keys[:-1]), least, jnp.argmax(out), jnp.argmin(out)

    others, least, greedy, worst = plans(jax.random.split(jax.random.key(9), 501))
    chex.assert_shape(others, (500, 4))
    assert others.dtype == jnp.int32 and least.dtype == jnp.int32
    assert not jnp.any(others == greedy)
    assert set(np.unique(others).tolist()) == set(range(N_ACTIONS)) - {int(greedy)}
    np.testing.assert_array_equal(least, [worst, worst])


def test_continuous_target_rules(continuous, states):
    policy, params = continuous
    obs = states[0]
    sched = Uniform(policy)  # default continuous rule: opposite

    @jax.jit
    def plans(k1, k2, k3):
        opp = target_plan("opposite", policy, params, obs, k1, 2)
        rnd = target_plan("random", policy, params, obs, k2, 50)
        dec = sched.decide(sched.make_params(2), k3, None, obs, jnp.int32(4), params)
        return policy.output(params, obs), opp, rnd, dec.plan

    with jax.debug_key_reuse(True):
        a, opp, rnd, uniform_plan = plans(*jax.random.split(jax.random.key(0), 3))
    chex.assert_shape(opp, (2, ACT_DIM))
    np.testing.assert_array_equal(opp[0], jnp.where(a > 0, -1.0, 1.0))
    assert jnp.all(opp[0] * a <= 0)  # steered hard the other way
    chex.assert_shape(rnd, (50, ACT_DIM))
    assert jnp.all((rnd >= -1.0) & (rnd <= 1.0)) and float(jnp.std(rnd)) > 0.3
    np.testing.assert_array_equal(uniform_plan, opp[:1])


def test_target_rule_must_match_action_space(discrete, continuous):
    with pytest.raises(ValueError, match=r"'opposite' does not apply.*DiscreteSpace"):
        Uniform(discrete[0], target="opposite")
    with pytest.raises(ValueError, match=r"'least_preferred' does not apply.*BoxSpace"):
        RandomTiming(continuous[0], target="least_preferred")
    with pytest.raises(ValueError, match="horizon"):
        EveryStep(discrete[0], horizon=0)
