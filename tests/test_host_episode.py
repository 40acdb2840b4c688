"""The Python-loop attacked episode (cpjax.attacks.host_episode) against the jitted driver.

On the JAX driving env both must give the same rows for the same seeds: CP with the learned model,
its matched random-timing control and a random-timing rule, in force mode and with C&W.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from cpjax import zoo
from cpjax.attacks.baselines import RandomTiming
from cpjax.attacks.critical_point import CPParams
from cpjax.protocol.host import HostStudy
from cpjax.protocol.study import Study, episode_rows

SEEDS = [0, 1, 2]
STEPS = 40


def _same(rows_a, rows_b):
    assert len(rows_a) == len(rows_b)
    for a, b in zip(rows_a, rows_b):
        for k in ("seed", "steps", "attacked", "crashed", "perturb_success", "first_attack"):
            assert a[k] == b[k], (k, a, b)
        for k in ("return", "l2_mean", "linf_max"):
            np.testing.assert_allclose(a[k], b[k], rtol=1e-4, atol=1e-4, err_msg=k)


def _studies(setup, force, scheduler=None):
    sched = scheduler or setup.scheduler
    args = (setup.env, setup.env_params, setup.policy, setup.victim_params, sched,
            None if force else setup.perturbation, setup.perturb_hyper, STEPS)
    return Study(*args, force=force), HostStudy(*args, force=force)


@pytest.fixture(scope="module")
def setup_force():
    return zoo.build_cp_attack("driving", perturbation="force")


def test_cp_and_control_rows_match_jitted_force(setup_force):
    s = setup_force
    jit_study, host_study = _studies(s, force=True)
    knob = CPParams(delta=jnp.float32(0.002), predictor=s.predictor_params)
    a = episode_rows(jit_study.run("attack", SEEDS, knob, 2), SEEDS)
    b = episode_rows(host_study.run("attack", SEEDS, knob, 2), SEEDS)
    assert sum(r["attacked"] for r in a) > 0  # the comparison exercises attacks
    _same(a, b)
    ref_a, ref_b = jit_study.reference(SEEDS), host_study.reference(SEEDS)
    _same(ref_a, ref_b)
    _same(jit_study.control(a, ref_a, knob), host_study.control(b, ref_b, knob))
    assert host_study.compiles()["attack"] == 1


def test_random_timing_rows_match_jitted_force(setup_force):
    s = setup_force
    sched = RandomTiming(s.policy, horizon=2)
    jit_study, host_study = _studies(s, force=True, scheduler=sched)
    p = RandomTiming.make_params(0.1)
    a = episode_rows(jit_study.run("attack", SEEDS, p, 4), SEEDS)
    b = episode_rows(host_study.run("attack", SEEDS, p, 4), SEEDS)
    assert sum(r["attacked"] for r in a) > 0
    _same(a, b)


def test_cw_rows_match_jitted():
    s = zoo.build_cp_attack("driving", perturbation="cw", cw_steps=10, cw_search=2)
    sched = RandomTiming(s.policy, horizon=1)
    jit_study, host_study = _studies(s, force=False, scheduler=sched)
    p = RandomTiming.make_params(0.2)
    a = episode_rows(jit_study.run("attack", SEEDS[:2], p, 3), SEEDS[:2])
    b = episode_rows(host_study.run("attack", SEEDS[:2], p, 3), SEEDS[:2])
    assert sum(r["attacked"] for r in a) > 0
    _same(a, b)


def test_host_episode_needs_a_perturbation_unless_forced(setup_force):
    s = setup_force
    study = HostStudy(s.env, s.env_params, s.policy, s.victim_params, s.scheduler, None, None, STEPS)
    with pytest.raises(ValueError, match="perturbation is required"):
        study.run("attack", SEEDS[:1], CPParams(delta=jnp.float32(1.0), predictor=s.predictor_params), 1)
