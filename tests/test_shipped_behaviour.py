"""Every shipped victim behaves as its manifest says (its natural return on a few seeds), and so do
the driving models (their one-step error on fresh transitions).

A manifest's ``natural`` is the mean and (population) std of the return over the seeds ``0..N-1``
(``cpjax.evaluation.natural_return``).  The checks, cheapest first:

* driving, driving-discrete, halfcheetah: ``natural_return`` on the seeds ``0..n-1``, a subset of the
  manifest's.  The mean of ``n`` of ``N`` values lies within ``3 s sqrt((1/n)(1 - n/N))`` of the mean of
  all ``N`` (three standard errors of a subsample without replacement); no crash the manifest did not
  count.
* hopper, walker2d: the victim in native MuJoCo (``HostMujoco``, the same model, float64, ~40x cheaper
  than MJX on a CPU), from its own reset noise: an independent sample, so within ``3 s sqrt(1/n + 1/N)``
  of the manifest's mean, and never falling where the manifest saw no fall.  Not halfcheetah: from
  ``HostMujoco``'s seed-0 starts it flips over in two of three episodes (returns ~3500 and ~850
  against 6038 ± 689 in MJX), so native MuJoCo is no stand-in for its MJX behaviour.
* inverted_pendulum: 1000 ± 0 in the manifest, one reward a step and never a fall: any prefix of
  ``L`` steps earns exactly ``L``; checked on a short prefix in the MJX env.

TORCS (the real simulator, 2000-step races) is left to ``cpjax torcs-victim``'s own evaluation; the
MuJoCo models, critics and antagonists are not run here (their manifests' figures come from MJX
episodes or native-MuJoCo data costing minutes on a CPU).
"""

from __future__ import annotations

import math
from pathlib import Path

import jax
import numpy as np
import pytest

from cpjax import zoo
from cpjax.envs import make
from cpjax.evaluation import natural_return

CHECKPOINTS = Path(zoo.__file__).parent / "checkpoints"
N_SEEDS = 3
JAX_ENVS = {"driving": 3, "driving-discrete": 3, "halfcheetah": 2}  # env: seeds (MJX: 2, ~15 s CPU each)
HOST_ENVS = ("hopper", "walker2d")
PREFIX_ENVS = {"inverted_pendulum": 200}
NOT_RUN = {"torcs": "the real TORCS simulator (not in CI)"}


def test_every_shipped_victim_is_checked_here():
    shipped = {p.parent.name for p in CHECKPOINTS.glob("*/victim_*.json")}
    assert shipped == set(JAX_ENVS) | set(HOST_ENVS) | set(PREFIX_ENVS) | set(NOT_RUN)
    assert set(zoo.DEFAULT_VICTIM) == shipped - set(NOT_RUN)


def _natural(env_name, env):
    policy, params, man = zoo.load_victim(zoo.resolve(None, env_name, "victim"), env)
    return policy, params, man["natural"]


@pytest.mark.parametrize("env_name", sorted(JAX_ENVS))
def test_victims_return_on_the_manifests_first_seeds_what_it_says(env_name):
    env = make(env_name)
    policy, params, nat = _natural(env_name, env)
    n, big_n = JAX_ENVS[env_name], nat["episodes"]
    ev = natural_return(env, env.default_params, policy, params, seeds=n, max_steps=nat["max_steps"])
    tol = 3 * nat["return_std"] * math.sqrt((1 / n) * (1 - n / big_n))
    assert abs(ev["return_mean"] - nat["return_mean"]) <= tol, (ev, nat, tol)
    assert ev["crashed"] <= nat["crashed"]
    if nat["crashed"] == 0:
        assert ev["steps_mean"] == nat["max_steps"]


@pytest.mark.parametrize("env_name", HOST_ENVS)
def test_mujoco_victims_return_what_their_manifest_says(env_name):
    from cpjax.envs.mujoco_host import HostMujoco

    env = make(env_name)
    policy, params, nat = _natural(env_name, env)
    host = HostMujoco(env_name, N_SEEDS, seed=0, max_steps=nat["max_steps"], mjx_env=env)
    act = jax.jit(jax.vmap(lambda o: policy.act(params, o)))
    obs = host.reset()
    ret, alive, fell = np.zeros(N_SEEDS), np.ones(N_SEEDS, bool), np.zeros(N_SEEDS, bool)
    while alive.any():
        obs, r, term, trunc, _ = host.step(np.asarray(act(obs), np.float64))
        ret += r * alive
        fell |= term & alive
        alive &= ~(term | trunc)
    n, big_n = N_SEEDS, nat["episodes"]
    tol = 3 * nat["return_std"] * math.sqrt(1 / n + 1 / big_n)
    assert abs(ret.mean() - nat["return_mean"]) <= tol, (ret, nat, tol)
    if nat["crashed"] == 0:
        assert not fell.any(), ret


@pytest.mark.parametrize("env_name", sorted(PREFIX_ENVS))
def test_a_never_falling_victim_earns_one_a_step(env_name):
    env = make(env_name)
    policy, params, nat = _natural(env_name, env)
    assert nat["crashed"] == 0 and nat["return_std"] == 0 and nat["return_mean"] == nat["max_steps"]
    steps = PREFIX_ENVS[env_name]
    ev = natural_return(env, env.default_params, policy, params, seeds=2, max_steps=steps)
    assert ev["crashed"] == 0 and ev["steps_mean"] == steps
    np.testing.assert_allclose(ev["return_mean"], steps, rtol=1e-6)


MODEL_ENVS = ("driving", "driving-discrete")  # the MuJoCo models: their data comes from native MuJoCo


@pytest.mark.parametrize("env_name", MODEL_ENVS)
def test_driving_models_predict_fresh_transitions_as_their_manifest_says(env_name):
    """The shipped model on transitions it never saw (another collection seed, the manifest's
    exploration): its one-step error, and its ratio to persistence's ("nothing changes"), within a
    factor 3 of the held-out ones recorded (an MSE over ~2000 heavy-tailed errors, against a 20 %
    hold-out of 256k), and the model beating persistence."""
    from cpjax.models.train import collect_transitions, evaluate_model

    env = make(env_name)
    policy, vparams, _ = zoo.load_victim(zoo.resolve(None, env_name, "victim"), env)
    model, mparams, man = zoo.load_model(zoo.resolve(None, env_name, "model"), env)
    data = collect_transitions(jax.random.key(12_345), env, env.default_params, policy, vparams, num_envs=8,
                               steps=250, random_prob=man["random_prob"])
    err = evaluate_model(model, mparams, data, horizons=(1,))
    for key in ("mse_1", "rel_1"):
        want = man["heldout_errors"][key]
        assert want / 3 <= err[key] <= 3 * want, (key, err[key], want)
    assert err["rel_1"] < 1.0
