"""The evaluation protocol: disjoint seeds, the matched random-timing control, and its statistics."""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.attacks.baselines import MatchedTiming, RandomTiming, block_starts, first_starts, matched_starts
from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint
from cpjax.models.dynamics import SimulatorPredictor
from cpjax.planners.enumerate import Enumerate, grid_actions
from cpjax.protocol.study import Seeds, Study, compare_with_control, select_best
from cpjax.protocol.stats import fisher_exact, mean_ci, sign_flip_test
from cpjax.types import BoxSpace

from fakes import CRITICAL_T, CliffEnv, ZeroPolicy, divergence_x


# ----------------------------------------------------------------------------------------- seeds
def test_split_never_lets_a_test_seed_into_tuning():
    s = Seeds.split(50, 50)
    assert len(s.tune) == 50 and len(s.test) == 50 and not set(s.tune) & set(s.test)
    with pytest.raises(ValueError, match="overlap"):
        Seeds(tune=(1, 2, 3), test=(3, 4))


def test_select_best_prefers_damage_then_fewer_attacks():
    s = [
        {"damaged": 3, "attacked_mean": 2.0, "return_mean": 10.0},
        {"damaged": 5, "attacked_mean": 2.0, "return_mean": 20.0},
        {"damaged": 5, "attacked_mean": 1.5, "return_mean": 30.0},
        {"damaged": 9, "attacked_mean": 9.0, "return_mean": 0.0},
    ]
    assert select_best(s) == 3
    assert select_best(s, max_attacked=2.0) == 2


# ------------------------------------------------------------------------------------ statistics
def test_fisher_exact_matches_known_tables():
    # Fisher's tea-tasting table [[3, 1], [1, 3]]: one-sided p = 17/70
    r = fisher_exact(3, 4, 1, 4)
    np.testing.assert_allclose(r["p_greater"], 17 / 70)
    np.testing.assert_allclose(r["p_two_sided"], 34 / 70)
    # no difference: p = 1 two-sided
    assert fisher_exact(5, 20, 5, 20)["p_two_sided"] == pytest.approx(1.0)
    assert fisher_exact(20, 20, 0, 20)["p_greater"] < 1e-10
    with pytest.raises(ValueError, match="hits exceed"):
        fisher_exact(5, 4, 0, 4)


def test_sign_flip_test_exact_and_monte_carlo():
    assert sign_flip_test([1.0] * 10)["p_greater"] == pytest.approx(1 / 1024)
    assert sign_flip_test([0.0] * 10)["p_two_sided"] == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    p = sign_flip_test(rng.normal(size=40))["p_two_sided"]  # Monte-Carlo branch, no effect
    assert 0.01 < p <= 1.0
    assert sign_flip_test(rng.normal(loc=2.0, size=40))["p_greater"] < 1e-3


def test_mean_ci():
    m, h = mean_ci([1.0, 2.0, 3.0, 4.0])
    assert m == 2.5 and h == pytest.approx(1.96 * np.std([1, 2, 3, 4], ddof=1) / 2)


# ----------------------------------------------------------------------------- matched timing
@pytest.mark.parametrize("horizon", [1, 3])
def test_matched_starts_place_exactly_the_count_uniformly(horizon):
    max_steps, length, count = 60, 45, 7
    draw = jax.jit(jax.vmap(lambda k: matched_starts(k, jnp.int32(count), jnp.int32(length), horizon, max_steps)))
    masks = np.asarray(draw(jax.random.split(jax.random.key(0), 6000)))
    starts = -(-count // horizon)
    assert (masks.sum(1) == starts).all()
    assert not masks[:, length - length % horizon:].any() if length % horizon else not masks[:, length:].any()
    assert not masks[:, [t for t in range(max_steps) if t % horizon]].any()  # non-overlapping plans
    # uniform over the slots below `length`: a chi-square test on the per-slot frequencies
    slots = length // horizon
    freq = masks[:, ::horizon][:, :slots].sum(0)
    expected = masks.shape[0] * starts / slots
    chi2 = ((freq - expected) ** 2 / expected).sum()
    assert chi2 < slots - 1 + 4 * np.sqrt(2 * (slots - 1)), chi2  # mean + 4 sd of chi2(slots-1)


def test_matched_starts_respect_short_episodes():
    mask = np.asarray(matched_starts(jax.random.key(1), jnp.int32(10), jnp.int32(4), 1, 20))
    assert mask.sum() == 4 and mask[:4].all()  # fewer slots than attacks: every slot


@flax.struct.dataclass
class FlatState:
    t: jax.Array


class FlatEnv:
    """Timing cannot matter: every step pays 1 - |a|, nothing carries over, no crash."""

    name = "flat"
    obs_dim = 2
    action_space = BoxSpace(act_dim=1)

    @property
    def default_params(self):
        return {}

    def observe(self, state, params):
        return jnp.stack([state.t.astype(jnp.float32), 0.0])

    def reset(self, key, params):
        s = FlatState(t=jnp.int32(0))
        return self.observe(s, params), s

    def step(self, key, state, action, params):
        s = FlatState(t=state.t + 1)
        done = s.t >= 40
        reward = 1.0 - jnp.abs(action[0])
        return self.observe(s, params), s, reward, done, {"crashed": jnp.bool_(False), "truncated": done}


def test_timing_that_cannot_matter_gives_no_significant_difference():
    env = FlatEnv()
    policy = ZeroPolicy(env.action_space)
    study = Study(env, env.default_params, policy, None, RandomTiming(policy), None, None, max_steps=40, force=True)
    seeds = Seeds.split(0, 20)
    ref = study.reference(seeds.test)
    params = RandomTiming.make_params(0.2)
    attack = study.run("attack", seeds.test, params, 3)
    from cpjax.protocol.study import episode_rows

    rows = episode_rows(attack, seeds.test)
    control = study.control(rows, ref, params)
    cmp = compare_with_control(rows, control, ref)
    assert cmp["control_attacked_matches"] == 20  # exactly the attack's count, every seed
    assert cmp["return_test"]["p_two_sided"] > 0.5 and cmp["crash_test"]["p_two_sided"] == pytest.approx(1.0)
    assert abs(cmp["return_diff_mean"]) < 1e-5


def test_a_known_critical_moment_beats_its_control_and_the_grid_compiles_once():
    """On the cliff env only t = 5 is critical: CP finds it, its random-timing control rarely does."""
    env = CliffEnv()
    policy = ZeroPolicy(env.action_space)
    cp = CriticalPoint(CPConfig(horizon_n=1, horizon_m=1), SimulatorPredictor(env), policy, divergence_x,
                       Enumerate(grid_actions(env.action_space, 5), horizon=1))
    study = Study(env, env.default_params, policy, None, cp, None, None, max_steps=12, force=True)
    seeds = Seeds.split(24, 24)  # one batch size: the grid, the test run and the reference share a compile
    out = study.tune_and_test(lambda d: CPParams(jnp.float32(d), env.default_params), [0.05, 5.0, 50.0], seeds, budget=1)
    assert out["chosen"] == 5.0  # Δ = 0.05 attacks at t = 0 (DAM 0.1 there), 50 never
    cmp = out["comparison"]
    assert cmp["attack"]["crashed"] == 24 and cmp["control"]["crashed"] < 10
    assert cmp["crash_test"]["p_greater"] < 1e-4
    assert cmp["control_attacked_matches"] == 24
    assert all(n == 1 for n in study.compiles().values()), study.compiles()
    assert CRITICAL_T < 12
    assert isinstance(MatchedTiming(cp).gate(MatchedTiming.make_params({}, jnp.zeros(12, bool)), jnp.int32(3)), jax.Array)


def test_monte_carlo_p_value_is_never_zero():
    p = sign_flip_test(np.full(40, 5.0), n_resamples=999)["p_greater"]
    assert p == pytest.approx(1 / 1000)


def test_the_grid_run_together_gives_the_per_value_results():
    """``together=True`` runs every Δ of the grid in one batched call: the same tuning summaries,
    the same choice and the same test rows as one call per value."""
    env = CliffEnv()
    policy = ZeroPolicy(env.action_space)
    cp = CriticalPoint(CPConfig(horizon_n=1, horizon_m=1), SimulatorPredictor(env), policy, divergence_x,
                       Enumerate(grid_actions(env.action_space, 5), horizon=1))
    study = Study(env, env.default_params, policy, None, cp, None, None, max_steps=12, force=True)
    seeds = Seeds.split(6, 6)
    knob = lambda d: CPParams(jnp.float32(d), env.default_params)  # noqa: E731
    grid = [0.05, 5.0, 50.0]
    seen = []
    apart = study.tune_and_test(knob, grid, seeds, budget=1)
    together = study.tune_and_test(knob, grid, seeds, budget=1, together=True, on_value=lambda v, s: seen.append(v),
                                   cached={0.05: apart["tuning"][0]["summary"]})
    assert seen == [5.0, 50.0]  # the cached value is not run again
    assert [t["summary"] for t in together["tuning"]] == [t["summary"] for t in apart["tuning"]]
    assert together["chosen"] == apart["chosen"] and together["test"] == apart["test"]
    per_value = study.run_grid("attack", seeds.tune, [knob(d) for d in grid], 1)
    assert [int(m.attacked.sum()) for m in per_value] == [int(study.run("attack", seeds.tune, knob(d), 1).attacked.sum())
                                                          for d in grid]


def test_fixed_seed_chunks_make_a_seed_independent_of_its_neighbours():
    """``Study(chunk=k)``: every call runs batches of exactly k seeds (one compiled shape), so a seed's
    episode is bit for bit the same whichever and however many seeds run beside it."""
    import dataclasses

    from cpjax import zoo
    from cpjax.agents.ppo.train import PPOConfig
    from cpjax.envs.toy import PointMass

    env = PointMass()
    cfg = PPOConfig(actor_hidden=(16, 16), critic_hidden=(8,))
    policy = zoo._victim_policy("ppo", dataclasses.asdict(cfg), env)
    vp = policy.init(jax.random.key(3), env.obs_dim)
    study = Study(env, env.default_params, policy, vp, RandomTiming(policy), None, None, max_steps=30, force=True,
                  chunk=4)
    few = {r["seed"]: r for r in study.reference([5, 0, 3])}
    many = {r["seed"]: r for r in study.reference(list(range(11)))}
    assert len({r["return"] for r in many.values()}) > 5  # the seeds differ, so misplaced rows would show
    for s in (0, 3, 5):
        assert few[s] == many[s]
    assert study.compiles() == {"none": 1}  # 3 and 11 seeds: one shape of 4
    whole = Study(env, env.default_params, policy, vp, RandomTiming(policy), None, None, max_steps=30, force=True)
    assert whole.reference([0, 1, 2, 3]) == study.reference([0, 1, 2, 3])  # a full chunk is the plain batch
    for bad in (-1, 1.5):
        with pytest.raises(ValueError, match="chunk"):
            Study(env, env.default_params, policy, vp, RandomTiming(policy), None, None, max_steps=30, chunk=bad)


# ------------------------------------------------------------- block and first-steps controls
@pytest.mark.parametrize("horizon", [1, 2])
def test_block_starts_put_the_count_back_to_back_uniformly(horizon):
    count, length, max_steps = 4, 30, 40
    draw = jax.jit(jax.vmap(lambda k: block_starts(k, jnp.int32(count), jnp.int32(length), horizon, max_steps)))
    masks = np.asarray(draw(jax.random.split(jax.random.key(0), 2000)))
    n_plans = -(-count // horizon)
    firsts = masks.argmax(1)
    for mask, first in zip(masks[:50], firsts[:50]):  # plan starts b, b + N, ...: count steps in a row
        assert np.flatnonzero(mask).tolist() == [first + i * horizon for i in range(n_plans)]
    assert firsts.min() == 0 and firsts.max() == length - n_plans * horizon  # the whole window, no further
    assert np.abs(np.bincount(firsts) / len(firsts) - 1 / (length - n_plans * horizon + 1)).max() < 0.03
    short = np.asarray(block_starts(jax.random.key(1), jnp.int32(10), jnp.int32(4), 1, 20))
    assert short[:10].all() and short.sum() == 10  # a block longer than the episode starts at 0


def test_first_starts_are_the_first_steps():
    assert np.flatnonzero(np.asarray(first_starts(None, jnp.int32(3), jnp.int32(9), 1, 12))).tolist() == [0, 1, 2]
    assert np.flatnonzero(np.asarray(first_starts(None, jnp.int32(3), jnp.int32(9), 2, 12))).tolist() == [0, 2]
    assert not np.asarray(first_starts(None, jnp.int32(0), jnp.int32(9), 1, 12)).any()


def test_each_control_timing_runs_the_attacks_count_when_it_says_and_records_the_steps():
    env = FlatEnv()
    policy = ZeroPolicy(env.action_space)
    study = Study(env, env.default_params, policy, None, RandomTiming(policy), None, None, max_steps=40, force=True)
    seeds = Seeds.split(0, 12)
    ref = study.reference(seeds.test)
    params = RandomTiming.make_params(0.2)
    from cpjax.protocol.study import episode_rows

    rows = episode_rows(study.run("attack", seeds.test, params, 3), seeds.test)
    assert all(len(r["attack_steps"]) == r["attacked"] for r in rows)  # the record of when it attacked
    runs = {t: study.control(rows, ref, params, timing=t) for t in ("random", "block", "first")}
    for timing, ctrl in runs.items():
        for a, c in zip(rows, ctrl):
            steps = c["attack_steps"]
            assert len(steps) == c["attacked"] == a["attacked"], timing
            if timing == "block" and steps:
                assert steps == list(range(steps[0], steps[0] + len(steps)))
            if timing == "first":
                assert steps == list(range(a["attacked"]))
    assert any(r["attack_steps"] != list(range(r["attacked"])) for r in runs["block"])  # not the first steps
    with pytest.raises(ValueError, match="unknown control timing"):
        study.control(rows, ref, params, timing="late")
    out = study.tune_and_test(RandomTiming.make_params, [0.2], Seeds.split(2, 12), 3, extra_controls=("block", "first"))
    assert {"control_block", "comparison_block", "control_first", "comparison_first"} <= set(out)
