"""The PPO loss on four hand-made samples, every term worked out by hand.

The "networks" are tables: observation ``i`` (one-hot) has logits ``LOGITS[i]`` and value ``VALUE[i]``,
so the ratios, the clipped and unclipped branches and the value clipping are chosen in advance.
"""

from __future__ import annotations

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.agents.distributions import Categorical
from cpjax.agents.ppo.losses import Batch, ppo_loss

EPS, VF, ENT = 0.2, 0.5, 0.01
LOGITS = np.array([[1.0, 0.0, -1.0], [0.5, 0.5, 0.0], [-2.0, 1.0, 0.0], [0.0, 0.0, 0.0]], np.float32)
ACTION = np.array([0, 1, 2, 0])
RATIO = np.array([1.5, 0.7, 1.1, 0.9])  # new / behaviour probability of the action taken
ADV = np.array([2.0, -1.0, 0.5, -3.0])
OLD_VALUE = np.array([1.0, 0.0, -0.5, 2.0])
VALUE = np.array([1.5, 0.1, -0.5, 1.0])
TARGET = np.array([2.0, -1.0, 0.0, 1.9])

NETS = SimpleNamespace(actor=SimpleNamespace(apply=lambda p, obs: Categorical(obs @ p)),
                       critic=SimpleNamespace(apply=lambda p, obs: obs @ p))
PARAMS = {"actor": jnp.asarray(LOGITS), "critic": jnp.asarray(VALUE, jnp.float32)}


def _log_softmax(z):
    z = z - z.max(-1, keepdims=True)
    return z - np.log(np.exp(z).sum(-1, keepdims=True))


def _batch(adv=ADV):
    new_logp = _log_softmax(LOGITS.astype(np.float64))[np.arange(4), ACTION]
    return Batch(obs=jnp.eye(4), action=jnp.asarray(ACTION, jnp.int32),
                 log_prob=jnp.asarray(new_logp - np.log(RATIO), jnp.float32),
                 value=jnp.asarray(OLD_VALUE, jnp.float32), advantage=jnp.asarray(adv, jnp.float32),
                 target=jnp.asarray(TARGET, jnp.float32))


def _entropy():
    logp = _log_softmax(LOGITS.astype(np.float64))
    return float(-(np.exp(logp) * logp).sum(-1).mean())


def test_every_term_matches_the_hand_computation():
    loss, m = ppo_loss(NETS, PARAMS, _batch(), EPS, VF, ENT, clip_value=True, normalize_advantage=False)
    # surrogate per sample, min(r A, clip(r, 0.8, 1.2) A):
    #   0: A > 0, r = 1.5 above 1.2 -> 1.2 * 2   =  2.4    (clipped)
    #   1: A < 0, r = 0.7 below 0.8 -> 0.8 * -1  = -0.8    (clipped)
    #   2: inside                   -> 1.1 * 0.5 =  0.55
    #   3: inside                   -> 0.9 * -3  = -2.7
    pg = -(2.4 - 0.8 + 0.55 - 2.7) / 4  # 0.1375
    # value error per sample, max((V - R)^2, (V_old + clip(V - V_old, +-0.2) - R)^2):
    #   0: V = 1.5 clipped to 1.2  -> max(0.25, 0.64) = 0.64
    #   1: within                  -> 1.21
    #   2: within                  -> 0.25
    #   3: V = 1.0 clipped to 1.8  -> max(0.81, 0.01) = 0.81
    v = 0.5 * (0.64 + 1.21 + 0.25 + 0.81) / 4  # 0.36375
    ent = _entropy()
    np.testing.assert_allclose(float(m["pg_loss"]), pg, rtol=1e-5)
    np.testing.assert_allclose(float(m["v_loss"]), v, rtol=1e-5)
    np.testing.assert_allclose(float(m["entropy"]), ent, rtol=1e-5)
    np.testing.assert_allclose(float(loss), pg + VF * v - ENT * ent, rtol=1e-5)
    np.testing.assert_allclose(float(m["clip_frac"]), 0.5)  # samples 0 and 1
    np.testing.assert_allclose(float(m["approx_kl"]), np.mean(RATIO - 1 - np.log(RATIO)), rtol=1e-4)


def test_unclipped_value_loss_and_normalised_advantages():
    _, m = ppo_loss(NETS, PARAMS, _batch(), EPS, VF, ENT, clip_value=False, normalize_advantage=False)
    np.testing.assert_allclose(float(m["v_loss"]), 0.5 * (0.25 + 1.21 + 0.25 + 0.81) / 4, rtol=1e-5)
    _, m = ppo_loss(NETS, PARAMS, _batch(), EPS, VF, ENT, clip_value=True, normalize_advantage=True)
    a = (ADV - ADV.mean()) / ADV.std()  # mean -0.375, population std
    surrogate = np.minimum(RATIO * a, np.clip(RATIO, 1 - EPS, 1 + EPS) * a)
    np.testing.assert_allclose(float(m["pg_loss"]), -surrogate.mean(), rtol=1e-5)


def test_clipped_samples_pass_no_policy_gradient():
    """The clip's purpose: samples 0 and 1 (outside the trust region, on the side that would gain)
    move no logit; sample 2's gradient is the hand-computed one."""
    def pg(actor):
        params = {**PARAMS, "actor": actor}
        return ppo_loss(NETS, params, _batch(), EPS, VF, 0.0, normalize_advantage=False)[1]["pg_loss"]

    g = np.asarray(jax.grad(pg)(PARAMS["actor"]))
    np.testing.assert_array_equal(g[:2], 0.0)
    # sample 2: d(-r A / 4)/d logits = -(A r / 4) (onehot(a) - softmax(z))
    p = np.exp(_log_softmax(LOGITS[2].astype(np.float64)))
    np.testing.assert_allclose(g[2], -(ADV[2] * RATIO[2] / 4) * (np.eye(3)[ACTION[2]] - p), rtol=1e-4)

    def vl(critic):
        params = {**PARAMS, "critic": critic}
        return ppo_loss(NETS, params, _batch(), EPS, VF, 0.0, normalize_advantage=False)[1]["v_loss"]

    gv = np.asarray(jax.grad(vl)(PARAMS["critic"]))
    assert gv[0] == 0.0  # the clipped branch is the larger: constant in V
    np.testing.assert_allclose(gv[3], 0.5 * 2 * (VALUE[3] - TARGET[3]) / 4, rtol=1e-5)


@pytest.mark.parametrize("eps", [0.05, 0.35, 0.6])
def test_the_clip_range_is_the_one_given(eps):
    _, m = ppo_loss(NETS, PARAMS, _batch(), eps, VF, ENT, normalize_advantage=False)
    surrogate = np.minimum(RATIO * ADV, np.clip(RATIO, 1 - eps, 1 + eps) * ADV)
    np.testing.assert_allclose(float(m["pg_loss"]), -surrogate.mean(), rtol=1e-5)
    np.testing.assert_allclose(float(m["clip_frac"]), np.mean(np.abs(RATIO - 1) > eps))
