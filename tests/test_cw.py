"""Tests of the targeted Carlini-Wagner L2 perturbation (cpjax/attacks/cw.py)."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.agents.networks import MLP, NetworkPolicy
from cpjax.attacks.cw import (
    CarliniWagner,
    CWConfig,
    CWHyper,
    apply_perturbation,
    perturbation_bounds,
)
from cpjax.attacks.fgsm import FGSM, FGSMHyper
from cpjax.types import BoxSpace, DiscreteSpace, Perturbation, PerturbationResult

OBS_DIM, N_ACTIONS, ACT_DIM, N_STATES = 8, 5, 2, 64
BOX = 2.0  # observation box [-BOX, BOX]^OBS_DIM


def _init(policy, seed):
    return jax.jit(policy.init, static_argnums=1)(jax.random.PRNGKey(seed), OBS_DIM)


def _batched(attack):
    """jit(vmap(attack)) over states and targets, sharing params and hyper-parameters."""
    return jax.jit(jax.vmap(attack, in_axes=(None, 0, 0, None)))


@pytest.fixture(scope="module")
def discrete():
    """A fixed random-init discrete MLP policy, states, and every (state, target) pair."""
    policy = NetworkPolicy(MLP((32, 32), N_ACTIONS), DiscreteSpace(N_ACTIONS))
    params = _init(policy, 0)
    states = jax.random.uniform(jax.random.PRNGKey(1), (N_STATES, OBS_DIM), minval=-1, maxval=1)
    obs = jnp.repeat(states, N_ACTIONS, axis=0)  # [S * n, obs_dim]
    targets = jnp.tile(jnp.arange(N_ACTIONS, dtype=jnp.int32), N_STATES)  # [S * n]
    attack = CarliniWagner(policy)
    hyper = CWHyper(obs_low=-BOX, obs_high=BOX)
    run = _batched(attack)
    return dict(
        policy=policy, params=params, obs=obs, targets=targets, attack=attack, hyper=hyper,
        run=run, result=run(params, obs, targets, hyper),
    )  # fmt: skip


@pytest.fixture(scope="module")
def continuous():
    """A fixed random-init tanh policy; targets are its outputs on other states (reachable)."""
    policy = NetworkPolicy(MLP((32, 32), ACT_DIM), BoxSpace(ACT_DIM))
    params = _init(policy, 2)
    k1, k2 = jax.random.split(jax.random.PRNGKey(3))
    obs = jax.random.uniform(k1, (4 * N_STATES, OBS_DIM), minval=-1, maxval=1)
    others = jax.random.uniform(k2, (4 * N_STATES, OBS_DIM), minval=-1, maxval=1)
    targets = jax.vmap(policy.output, in_axes=(None, 0))(params, others)
    attack = CarliniWagner(policy)
    hyper = CWHyper(tol=0.05, obs_low=-1.0, obs_high=1.0)
    run = _batched(attack)
    return dict(
        policy=policy, params=params, obs=obs, targets=targets, attack=attack, hyper=hyper,
        run=run, result=run(params, obs, targets, hyper),
    )  # fmt: skip


# ---------------------------------------------------------------------------------- discrete
def test_is_a_perturbation(discrete):
    assert isinstance(discrete["attack"], Perturbation)
    assert isinstance(discrete["result"], PerturbationResult)


def test_discrete_flips_to_every_target(discrete):
    res = discrete["result"]
    success = np.asarray(res.success)
    print(
        f"\ndiscrete C&W: success {success.mean():.4f},"
        f" mean L2 {float(res.l2[success].mean()):.3f},"
        f" mean Linf {float(res.linf[success].mean()):.3f}"
    )
    assert success.mean() >= 0.99
    # every target is reached on at least most states (not only the easy ones)
    per_target = success.reshape(N_STATES, N_ACTIONS).mean(axis=0)
    assert per_target.min() >= 0.95, per_target


def test_discrete_success_flag_is_truthful(discrete):
    res, policy, params = discrete["result"], discrete["policy"], discrete["params"]
    actions = jax.vmap(policy.act, in_axes=(None, 0))(params, res.adv_obs)
    reached = np.asarray(actions == discrete["targets"])
    np.testing.assert_array_equal(np.asarray(res.success), reached)


def test_adv_obs_inside_box_and_norms_consistent(discrete):
    res, obs = discrete["result"], discrete["obs"]
    chex.assert_shape(res.adv_obs, obs.shape)
    chex.assert_shape([res.success, res.l2, res.linf], (obs.shape[0],))
    assert jnp.all(res.adv_obs >= -BOX) and jnp.all(res.adv_obs <= BOX)
    d = res.adv_obs - obs
    np.testing.assert_allclose(res.l2, jnp.linalg.norm(d, axis=-1), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(res.linf, jnp.max(jnp.abs(d), axis=-1), rtol=1e-6)
    assert jnp.all(res.linf <= res.l2 + 1e-6)


def test_target_already_taken_needs_no_perturbation(discrete):
    res, policy, params = discrete["result"], discrete["policy"], discrete["params"]
    clean = jax.vmap(policy.act, in_axes=(None, 0))(params, discrete["obs"])
    already = np.asarray(clean == discrete["targets"])
    assert already.any()
    np.testing.assert_array_equal(np.asarray(res.l2)[already], 0.0)


def test_small_l2_relative_to_a_long_search(discrete):
    """The cheap default search is close to a long one (a proxy for the L2 optimum)."""
    long_attack = CarliniWagner(discrete["policy"], CWConfig(steps=200, search_steps=8))
    n = 40  # a subset keeps the test fast
    args = (discrete["params"], discrete["obs"][:n], discrete["targets"][:n])
    long = _batched(long_attack)(*args, discrete["hyper"].replace(lr=0.01))
    short = jax.tree.map(lambda x: x[:n], discrete["result"])
    both = np.asarray(long.success & short.success)
    assert both.mean() >= 0.95
    assert float(short.l2[both].mean()) <= 1.05 * float(long.l2[both].mean())


def test_cold_start_variant_also_succeeds(discrete):
    """``warm_start=False`` is C&W's restart from zero at every binary-search step."""
    cold = CarliniWagner(discrete["policy"], CWConfig(warm_start=False))
    n = 40
    res = _batched(cold)(
        discrete["params"], discrete["obs"][:n], discrete["targets"][:n], discrete["hyper"]
    )
    assert float(res.success.mean()) >= 0.95


def test_linf_cap_is_respected(discrete):
    hyper = discrete["hyper"].replace(eps=0.1)
    res = discrete["run"](discrete["params"], discrete["obs"], discrete["targets"], hyper)
    assert jnp.all(res.linf <= 0.1)
    assert jnp.all(jnp.abs(res.adv_obs - discrete["obs"]) <= 0.1)
    # a tight cap makes some targets unreachable: those report failure
    assert not jnp.all(res.success)


# -------------------------------------------------------------------------------- continuous
def test_continuous_reaches_target_within_tolerance(continuous):
    res, policy, params = continuous["result"], continuous["policy"], continuous["params"]
    success = np.asarray(res.success)
    print(
        f"\ncontinuous C&W: success {success.mean():.4f},"
        f" mean L2 {float(res.l2[success].mean()):.3f},"
        f" mean Linf {float(res.linf[success].mean()):.3f}"
    )
    assert success.mean() >= 0.99
    outputs = jax.vmap(policy.output, in_axes=(None, 0))(params, res.adv_obs)
    err = jnp.max(jnp.abs(outputs - continuous["targets"]), axis=-1)
    np.testing.assert_array_equal(success, np.asarray(err <= continuous["hyper"].tol))
    assert jnp.all(res.adv_obs >= -1.0) and jnp.all(res.adv_obs <= 1.0)


def test_continuous_tolerance_is_traced(continuous):
    """A looser tolerance is a traced change: success cannot drop, the L2 cannot grow much."""
    hyper = continuous["hyper"].replace(tol=0.2)
    res = continuous["run"](continuous["params"], continuous["obs"], continuous["targets"], hyper)
    assert res.success.mean() >= continuous["result"].success.mean()
    assert float(res.l2.mean()) < float(continuous["result"].l2.mean())


# ----------------------------------------------------------------------------------- numerics
EXTREME = [  # (observation value, hyper-parameters)
    (1e6, CWHyper()),
    (1e30, CWHyper(c=1e10)),
    (0.3, CWHyper(c=1e30)),
    (0.3, CWHyper(c=1e-30, lr=1e6)),
    (0.3, CWHyper(kappa=1e30)),
    (1.0, CWHyper(obs_low=-1.0, obs_high=1.0)),  # obs on the box corner
    (0.3, CWHyper(obs_low=0.3, obs_high=0.3)),  # degenerate box
    (0.3, CWHyper(eps=0.0)),
    (-1e4, CWHyper(c=1e20, lr=10.0, obs_low=-1e4, obs_high=1e4, eps=1e3)),
]


@pytest.mark.parametrize("case", ["discrete", "continuous"])
def test_no_nan_for_extreme_inputs(request, case):
    """Extreme observations / constants / boxes: no NaN, box and cap kept, finite gradients.

    The cases are stacked and the attack is vmapped over the hyper-parameters too, which is also
    how a sweep over c or lr can run in one compiled call.
    """
    fx = request.getfixturevalue(case)
    attack, params = fx["attack"], fx["params"]
    target = jnp.int32(3) if case == "discrete" else jnp.array([0.99, -0.99])
    obs = jnp.stack([jnp.full((OBS_DIM,), v, jnp.float32) for v, _ in EXTREME])
    hyper = jax.tree.map(lambda *xs: jnp.asarray(xs, jnp.float32), *[h for _, h in EXTREME])

    @jax.jit
    def run(obs, hyper):
        def objective(dx):
            return attack.objective(params, obs, dx, target, hyper.c, hyper)[0]

        return attack(params, obs, target, hyper), jax.grad(objective)(jnp.full((OBS_DIM,), 1e-3))

    res, grad = jax.vmap(run)(obs, hyper)
    for leaf in (res.adv_obs, res.l2, res.linf):
        assert not jnp.any(jnp.isnan(leaf))
    assert jnp.all(res.adv_obs >= hyper.obs_low[:, None])
    assert jnp.all(res.adv_obs <= hyper.obs_high[:, None])
    assert jnp.all(res.linf <= hyper.eps)
    assert jnp.all(jnp.isfinite(grad))


def test_helpers_respect_box_and_budget_exactly():
    rng = np.random.default_rng(7)
    obs = jnp.asarray(rng.normal(size=20000) * 10.0, jnp.float32)
    eps = jnp.asarray(rng.uniform(1e-4, 3.0, size=20000), jnp.float32)
    dx = jnp.asarray(np.sign(rng.normal(size=20000)), jnp.float32) * eps
    low, high = obs - 0.5 * eps, obs + 2.0 * eps

    @jax.jit
    def perturb(obs, dx, low, high, eps):
        lo, hi = perturbation_bounds(obs, low, high, eps)
        return apply_perturbation(obs, jnp.clip(dx, lo, hi), low, high, eps)

    assert jnp.any(jnp.abs((obs + dx) - obs) > eps)  # naive float arithmetic overshoots
    adv = perturb(obs, dx, low, high, eps)
    assert jnp.all(jnp.abs(adv - obs) <= eps)  # exactly, despite float rounding
    assert jnp.all((adv >= low) & (adv <= high))
    adv = perturb(obs, dx, jnp.full_like(obs, -jnp.inf), jnp.full_like(obs, jnp.inf), eps)
    assert jnp.all(jnp.abs(adv - obs) <= eps)
    # a clean observation outside its box (e.g. a car sliding faster than the speedY bound) is not
    # pulled into the box: it moves by at most eps, towards the box or not at all
    above = obs + 1.0 + 3.0 * eps  # the box lies above obs, farther than eps
    adv = perturb(obs, dx, above, above + 1.0, eps)
    assert jnp.all(jnp.abs(adv - obs) <= eps)
    assert jnp.all(adv >= obs)
    assert jnp.all(jnp.where(dx > 0, adv > obs, adv == obs))


def test_attacks_keep_eps_for_an_observation_outside_the_box(discrete):
    attack, params = discrete["attack"], discrete["params"]
    obs = discrete["obs"][:8] * 0.0 + 3.0 * BOX  # every entry far above the box [-BOX, BOX]
    hyper = discrete["hyper"].replace(eps=jnp.float32(0.1))
    res = jax.vmap(attack, in_axes=(None, 0, 0, None))(params, obs, discrete["targets"][:8], hyper)
    assert jnp.all(res.linf <= 0.1)
    fgsm = FGSM(attack.policy)
    fres = jax.vmap(fgsm, in_axes=(None, 0, 0, None))(
        params, obs, discrete["targets"][:8], FGSMHyper(eps=0.1, obs_low=-BOX, obs_high=BOX))
    assert jnp.all(fres.linf <= 0.1 + 1e-7)


# ------------------------------------------------------------------------- vmap and retracing
def test_vmap_matches_single_instance(discrete):
    attack, params, hyper = discrete["attack"], discrete["params"], discrete["hyper"]
    single = jax.jit(attack)
    for i in (0, 7, 13):
        res = single(params, discrete["obs"][i], discrete["targets"][i], hyper)
        batched = jax.tree.map(lambda x: x[i], discrete["result"])
        chex.assert_trees_all_close(res, batched, atol=1e-5)


def test_same_inputs_same_result(discrete):
    args = (discrete["params"], discrete["obs"], discrete["targets"], discrete["hyper"])
    again = discrete["run"](*args)
    chex.assert_trees_all_equal(again, discrete["result"])


def test_sweep_over_c_lr_kappa_does_not_retrace(discrete):
    attack = discrete["attack"]

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(params, obs, targets, hyper):
        return jax.vmap(attack, in_axes=(None, 0, 0, None))(params, obs, targets, hyper)

    obs, targets = discrete["obs"][:16], discrete["targets"][:16]
    rates = []
    for c in (0.01, 1.0, 100.0):
        for lr in (0.02, 0.1):
            hyper = discrete["hyper"].replace(c=c, lr=lr, kappa=0.1 * lr)
            rates.append(float(run(discrete["params"], obs, targets, hyper).success.mean()))
    assert min(rates) >= 0.9


# ---------------------------------------------------------------------------------- validation
def test_invalid_configuration_is_rejected(discrete):
    policy = discrete["policy"]
    with pytest.raises(ValueError, match="steps"):
        CarliniWagner(policy, CWConfig(steps=0))
    with pytest.raises(ValueError, match="search_steps"):
        CarliniWagner(policy, CWConfig(search_steps=0))
    with pytest.raises(ValueError, match="band_margin"):
        CarliniWagner(policy, CWConfig(band_margin=1.0))
    with pytest.raises(TypeError, match="action_space"):
        CarliniWagner(object())
    assert CarliniWagner(policy) == discrete["attack"]
    assert hash(CarliniWagner(policy)) == hash(discrete["attack"])
