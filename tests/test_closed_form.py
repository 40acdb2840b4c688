"""PGD, FGSM, MAD and C&W against closed-form optima on linear victims.

On a linear policy ``a = w . s + b`` every one of these problems has a known answer:

* the L-inf box ``|dx_i| <= eps * scale_i`` moves the action by at most ``eps * sum_i |w_i| scale_i``,
  at the corner ``dx = eps * scale * sign(w) * sign(a' - a)`` (a target out of reach);
* each signed step of size ``step * eps * scale`` moves the action by ``step * eps * ||w * scale||_1``,
  so after ``k`` steps from ``dx = 0`` the move is ``min(k * step, 1) * eps * ||w * scale||_1``, and a
  reachable target is met to within half a step's move;
* MAD on a linear-Gaussian policy (fixed std ``sigma``): the KL ``(w . dx)^2 / (2 sigma^2)`` is largest at
  a corner ``dx = +- eps * scale * sign(w)``, where it is ``(eps ||w * scale||_1)^2 / (2 sigma^2)``; a random
  start is at most ``2 eps scale_i`` from it per coordinate: ``ceil(2 / step)`` steps reach it;
* C&W's smallest L2 perturbation bringing ``w . s + b`` within ``tol`` of ``a'`` is the projection onto the
  band: ``(|a' - a| - tol) / ||w||_2`` along ``w``; on a two-class linear classifier the smallest flip is
  the distance to the decision hyperplane, ``(z_0 - z_1) / ||w_0 - w_1||_2``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.attacks.cw import CarliniWagner, CWConfig, CWHyper
from cpjax.attacks.pgd import PGD, EpsHyper, PGDConfig
from cpjax.types import BoxSpace, DiscreteSpace

W = np.array([0.8, -1.5, 0.3, 2.0], np.float32)
B = np.float32(0.2)
SCALE = np.array([1.0, 0.5, 2.0, 0.25], np.float32)
OBS = np.array([0.3, -0.2, 1.0, 0.5], np.float32)
EPS = 0.1


class Linear:
    """``a = w . s + b``, one action, unsquashed (its mean, for a linear-Gaussian policy)."""

    action_space = BoxSpace(act_dim=1)

    def output(self, params, obs):
        return (obs @ params["w"] + params["b"])[None]

    def act(self, params, obs):
        return self.output(params, obs)


class LinearClassifier:
    """Logits ``z = W s + b`` over two actions."""

    action_space = DiscreteSpace(2)

    def output(self, params, obs):
        return params["w"] @ obs + params["b"]

    def act(self, params, obs):
        return jnp.argmax(self.output(params, obs))


PARAMS = {"w": jnp.asarray(W), "b": jnp.asarray(B)}
A0 = float(OBS @ W + B)
REACH = EPS * float(np.abs(W * SCALE).sum())  # the largest move of the action in the box


def _attack(pgd, target, step=0.25):
    hyper = EpsHyper.create(EPS, scale=SCALE, step=step, tol=1e-3, seed=3)
    return jax.jit(pgd.__call__)(PARAMS, jnp.asarray(OBS), jnp.asarray([target], jnp.float32), hyper)


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("steps,random_start", [(1, False), (2, False), (3, False), (10, False), (10, True)])
def test_pgd_toward_an_unreachable_target_moves_by_the_closed_form(sign, steps, random_start):
    target = A0 + sign * 10 * REACH
    res = _attack(PGD(Linear(), PGDConfig(steps=steps, objective="target", random_start=random_start)), target)
    dx = np.asarray(res.adv_obs) - OBS
    moved = float(np.asarray(Linear().output(PARAMS, res.adv_obs))[0]) - A0
    if random_start:  # from anywhere in the box, ceil(2 / 0.25) = 8 <= 10 steps reach the corner
        frac = 1.0
    else:  # k steps of 0.25 eps from 0, the last iterate the best
        frac = min(0.25 * steps, 1.0)
    np.testing.assert_allclose(moved, sign * frac * REACH, rtol=1e-5)
    if frac == 1.0:
        np.testing.assert_allclose(dx, sign * EPS * SCALE * np.sign(W), rtol=1e-5)


def test_fgsm_is_one_full_step_to_the_corner():
    res = _attack(PGD.fgsm(Linear()), A0 - 10 * REACH, step=1.0)
    np.testing.assert_allclose(np.asarray(res.adv_obs) - OBS, -EPS * SCALE * np.sign(W), rtol=1e-5)


@pytest.mark.parametrize("frac", [0.3, 0.55, 0.8])
def test_pgd_meets_a_reachable_target_within_half_a_step(frac):
    target = A0 + frac * REACH
    res = _attack(PGD(Linear(), PGDConfig(steps=10, objective="target", random_start=False)), target)
    got = float(np.asarray(Linear().output(PARAMS, res.adv_obs))[0])
    assert abs(got - target) <= 0.5 * 0.25 * REACH + 1e-6, (got, target)
    assert np.all(np.abs(np.asarray(res.adv_obs) - OBS) <= EPS * SCALE + 1e-7)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_mad_reaches_the_largest_kl_of_a_linear_gaussian_policy(seed):
    sigma = 0.5
    hyper = EpsHyper.create(EPS, scale=SCALE, step=0.25, tol=1e-3, seed=seed)
    mad = PGD.mad(Linear(), steps=8)  # ceil(2 / 0.25): enough from any start
    res = jax.jit(mad.__call__)(PARAMS, jnp.asarray(OBS), jnp.zeros((1,)), hyper)
    dmu = float(np.asarray(Linear().output(PARAMS, res.adv_obs))[0]) - A0
    kl = dmu ** 2 / (2 * sigma ** 2)
    np.testing.assert_allclose(kl, REACH ** 2 / (2 * sigma ** 2), rtol=1e-4)
    dx = np.asarray(res.adv_obs) - OBS
    np.testing.assert_allclose(np.abs(dx), EPS * SCALE, rtol=1e-5)  # a corner
    assert len({tuple(np.sign(dx * W))}) == 1 and abs(np.sign(dx * W).sum()) == 4  # the one aligned with w


def test_mad_with_too_few_steps_stays_below_the_optimum():
    """The bound above is tight: one step from a random start cannot reach the corner."""
    hyper = EpsHyper.create(EPS, scale=SCALE, step=0.25, tol=1e-3, seed=0)
    res = jax.jit(PGD.mad(Linear(), steps=1).__call__)(PARAMS, jnp.asarray(OBS), jnp.zeros((1,)), hyper)
    dmu = float(np.asarray(Linear().output(PARAMS, res.adv_obs))[0]) - A0
    assert abs(dmu) < REACH * (1 - 1e-3)


CW = CWConfig(steps=30, search_steps=6)
LR = 0.02


@pytest.mark.parametrize("gap", [0.5, 1.0, -2.0])
def test_cw_finds_the_projection_onto_the_tolerance_band(gap):
    tol = 0.05
    hyper = CWHyper(c=1.0, lr=LR, tol=tol)
    res = jax.jit(CarliniWagner(Linear(), CW).__call__)(PARAMS, jnp.asarray(OBS), jnp.asarray([A0 + gap]), hyper)
    assert bool(res.success)
    norm = float(np.linalg.norm(W))
    d_min = (abs(gap) - tol) / norm  # the true optimum (the band's edge)
    d_aim = (abs(gap) - (1 - CW.band_margin) * tol) / norm  # where C&W's hinge aims
    l2 = float(res.l2)
    assert l2 >= d_min - 1e-5  # nothing beats the projection
    # an Adam step moves a coordinate by up to lr, less as its moments settle: after 30 x 6 steps the
    # best success lies within lr / 4 of the aim (seen: within 0.0013 = lr / 15)
    assert l2 <= d_aim + LR / 4, (l2, d_min, d_aim)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cw_flips_a_linear_classifier_at_the_hyperplane_distance(seed):
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(2, 4)).astype(np.float32)
    obs = rng.normal(size=4).astype(np.float32)
    z = w @ obs
    b = np.array([0.0, 0.0], np.float32)
    target = int(np.argmin(z))
    params = {"w": jnp.asarray(w), "b": jnp.asarray(b)}
    res = jax.jit(CarliniWagner(LinearClassifier(), CW).__call__)(params, jnp.asarray(obs), jnp.int32(target),
                                                                   CWHyper(c=1.0, lr=LR))
    normal = w[target] - w[1 - target]
    d = float(z[1 - target] - z[target]) / float(np.linalg.norm(normal))
    assert bool(res.success)
    l2 = float(res.l2)
    assert d - 1e-5 <= l2 <= d + LR / 4, (l2, d)
