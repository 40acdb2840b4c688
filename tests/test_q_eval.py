"""Fitted Q evaluation of a fixed policy (cpjax/agents/q_eval.py), ``cpjax train-critic``, and the
critic attack on a fitted critic.

The fake env: the observation ``x`` is drawn in ``[-1, 1]`` at reset and never changes; the reward
is ``x + a``; an episode with ``x > 0.5`` terminates after its first step, every other one is
truncated after ``max_steps``.  Under ``pi(x) = k x`` the infinite-horizon action value is known in
closed form: ``Q(x, a) = x + a + gamma V(x)`` with ``V(x) = (1 + k) x / (1 - gamma)`` (``x <= 0.5``),
``Q(x, a) = x + a`` (``x > 0.5``).  Truncation after 20 steps leaves ``gamma^20 = 12 %`` of the value
in the tail: fitted Q only matches the closed form if it bootstraps through truncation.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.agents.q_eval import (QCritic, QEvalConfig, collect_rollouts, discounted_returns, fit_q, split_envs,
                                 td_errors)
from cpjax.types import BoxSpace
from fakes import cli_fails

GAMMA, K = 0.9, 0.5


class FakeHostEnv:
    """``HostMujoco``'s interface on the constant-state env of the module docstring."""

    obs_dim, act_dim = 1, 1

    def __init__(self, num_envs: int, seed: int = 0, max_steps: int = 20):
        self.num_envs, self.max_steps = num_envs, max_steps
        self.rng = np.random.default_rng(seed)
        self.x = np.zeros((num_envs, 1), np.float32)
        self.t = np.zeros(num_envs, int)

    def reset(self):
        self.x = self.rng.uniform(-1, 1, (self.num_envs, 1)).astype(np.float32)
        self.t[:] = 0
        return self.x.copy()

    def step(self, a):
        a = np.clip(a, -1, 1)
        r = (self.x + a)[:, 0].astype(np.float32)
        self.t += 1
        final = self.x.copy()
        term = self.x[:, 0] > 0.5
        trunc = ~term & (self.t >= self.max_steps)
        done = term | trunc
        self.x[done] = self.rng.uniform(-1, 1, (int(done.sum()), 1))
        self.t[done] = 0
        return self.x.copy(), r, term, trunc, final


@dataclasses.dataclass(frozen=True)
class Linear:
    """``pi(x) = k x``: a ``Policy`` of one action."""

    action_space: BoxSpace = BoxSpace(act_dim=1)

    def output(self, params, obs):
        return params["k"] * obs

    def act(self, params, obs):
        return self.output(params, obs)


def closed_form(x, a):
    v = (1 + K) * x / (1 - GAMMA)
    return x + a + np.where(x > 0.5, 0.0, GAMMA * v)


@pytest.fixture(scope="module")
def fitted():
    policy, pparams = Linear(), {"k": jnp.float32(K)}
    data = collect_rollouts(0, FakeHostEnv(16, seed=0), policy, pparams, steps=250, action_noise=0.6)
    train, test = split_envs(data, 0.25)
    critic = QCritic(1, 1, hidden=(64, 64))
    cfg = QEvalConfig(gamma=GAMMA, steps=6000, batch_size=256, lr=1e-3, tau=0.01, chunk=1000, seed=0)
    params, hist = fit_q(critic, policy, pparams, train, cfg, progress=False)
    return critic, params, hist, policy, pparams, test


def test_collect_records_rewards_and_both_ends(fitted):
    *_, test = fitted
    assert test.reward.shape == test.terminated.shape == test.truncated.shape == test.obs.shape[:2]
    assert bool(jnp.any(test.terminated)) and bool(jnp.any(test.truncated))
    assert not bool(jnp.any(test.terminated & test.truncated))
    np.testing.assert_allclose(test.reward, (test.obs + test.action)[..., 0], atol=1e-6)


def test_fitted_q_matches_the_closed_form(fitted):
    critic, params, hist, *_ = fitted
    assert hist["loss"][-1] < hist["loss"][0]
    xs = np.concatenate([np.linspace(-0.9, 0.35, 12), np.linspace(0.65, 0.9, 4)]).astype(np.float32)
    for da in (0.0, -0.3, 0.3):
        a = np.clip(K * xs + da, -1, 1)
        q = np.asarray(jax.vmap(critic, in_axes=(None, 0, 0))(params, xs[:, None], a[:, None]))
        want = closed_form(xs, a)
        # the spread of Q over x is ~20: within 0.5 everywhere, a tail ignored would be off by up to 1.7
        np.testing.assert_allclose(q, want, atol=0.5)


def test_fitted_q_agrees_with_monte_carlo_returns(fitted):
    """On clean episodes long enough for the tail to vanish: Q(x_0, pi(x_0)) ~ the discounted return."""
    critic, params, _, policy, pparams, _ = fitted
    env = FakeHostEnv(32, seed=7, max_steps=200)
    clean = collect_rollouts(1, env, policy, pparams, steps=200, action_noise=0.0)
    g = discounted_returns(clean.reward, clean.terminated | clean.truncated, GAMMA)[0]
    q = np.asarray(jax.vmap(critic, in_axes=(None, 0, 0))(params, clean.obs[0], clean.action[0]))
    x = np.asarray(clean.obs[0, :, 0])
    away = np.abs(x - 0.5) > 0.1  # the closed form jumps at x = 0.5
    assert np.corrcoef(q[away], g[away])[0, 1] > 0.99
    assert np.sqrt(np.mean((q[away] - g[away]) ** 2)) < 0.5


def test_td_error_is_small_on_held_out_episodes(fitted):
    critic, params, _, policy, pparams, test = fitted
    td = td_errors(critic, params, policy, pparams, test, GAMMA)
    assert td["td_rmse"] < 0.25 and td["td_rmse_over_q_std"] < 0.05, td


def test_discounted_returns_restart_at_episode_ends():
    r = np.ones((4, 1))
    done = np.array([[False], [True], [False], [False]])
    np.testing.assert_allclose(discounted_returns(r, done, 0.5)[:, 0], [1.5, 1.0, 1.5, 1.0])


def test_the_critic_attack_lowers_q_of_the_fitted_critic(fitted):
    """PGD with the critic objective inside the ε-box: Q(s, pi(s + dx)) below Q(s, pi(s))."""
    from cpjax.attacks.pgd import PGD, EpsHyper, PGDConfig

    critic, params, _, policy, pparams, _ = fitted
    attack = PGD(policy, PGDConfig(steps=5, objective="critic", random_start=False), critic=critic)
    hyper = EpsHyper.create(0.2, 1.0, step=0.25, critic=params)
    xs = jnp.linspace(-0.9, 0.35, 9)[:, None]
    res = jax.vmap(attack, in_axes=(None, 0, None, None))(pparams, xs, jnp.zeros(1), hyper)
    q = jax.vmap(critic, in_axes=(None, 0, 0))
    clean = q(params, xs, jax.vmap(policy.act, in_axes=(None, 0))(pparams, xs))
    attacked = q(params, xs, jax.vmap(policy.act, in_axes=(None, 0))(pparams, res.adv_obs))
    assert bool(jnp.all(res.success)) and bool(jnp.all(attacked < clean - 0.05))
    assert bool(jnp.all(jnp.abs(res.adv_obs - xs) <= 0.2 + 1e-6))
