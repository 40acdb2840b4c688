"""The tuning / test split checked on what ran, not on the seed lists.

On the seeded cliff every seed has its own start ``x_0`` (which the return fingerprints) and its own
critical step ``t_c``; the knob is *when* to force the crashing action.  The truth, seed by seed, is
taken from the episode driver's recorded trajectories, outside the protocol.  A study's tuning
summaries, chosen knob, test rows, control rows and references must all agree with the episodes of
the seeds they name; a study made to leak (tuning on the test seeds, or testing on the tuning seeds)
must be caught.
"""

from __future__ import annotations

from collections import Counter

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.attacks.episode import AttackParams, EpisodeConfig, make_episode_fn
from cpjax.protocol.study import Seeds, Study, select_best, summarize
from fakes import AtStep, SeededCliffEnv, ZeroPolicy

MAX_STEPS = 12
GRID = [3, 4, 5, 6, 7, 8]  # the critical step can be any of these
SEEDS = Seeds.split(8, 8)


@pytest.fixture(scope="module")
def world():
    env = SeededCliffEnv()
    policy = ZeroPolicy(env.action_space)
    return env, policy


@pytest.fixture(scope="module")
def truth(world):
    """Per seed (tuning and test): the observed start and critical step, the unattacked return, and
    the return / crash of the episode attacked at each step 0..MAX_STEPS-1, straight from the
    driver's recorded trajectories."""
    env, policy = world
    fn = jax.jit(make_episode_fn(EpisodeConfig(max_steps=MAX_STEPS, force=True, record=True), env, policy,
                                 AtStep(), None))
    seeds = list(SEEDS.tune) + list(SEEDS.test)
    keys = jax.vmap(jax.random.key)(jnp.asarray(seeds, jnp.int32))
    out = {}
    for k in [-1] + list(range(MAX_STEPS)):  # -1: never attacked
        m, trace = fn(keys, env.default_params, None,
                      AttackParams(scheduler={"t": jnp.int32(k)}, perturb=None, budget=jnp.int32(1)))
        obs0 = np.asarray(trace["obs"][0])  # [B, 3]: the first observation of each seed's episode
        for i, s in enumerate(seeds):
            row = out.setdefault(s, {"x0": float(obs0[i, 0]), "t_crit": int(obs0[i, 2]), "ret": {}, "crashed": {}})
            assert row["x0"] == float(obs0[i, 0])  # the start depends on the seed only
            row["ret"][k], row["crashed"][k] = float(m.ret[i]), bool(m.crashed[i])
    return out


def expected_choice(truth, seeds):
    """The knob the protocol's rule picks on these seeds' true episodes."""
    ref = [{"seed": s, "return": truth[s]["ret"][-1], "crashed": False} for s in seeds]

    def rows(k):
        return [{"seed": s, "return": truth[s]["ret"][k], "attacked": 1, "crashed": truth[s]["crashed"][k],
                 "perturb_success": 1, "l2_mean": 0.0, "linf_max": 0.0} for s in seeds]

    return GRID[select_best([summarize(rows(k), ref) for k in GRID])]


def audit(out, truth):
    """Every number of a ``tune_and_test`` result comes from the episodes of the seeds it names."""
    close = lambda a, b: abs(a - b) < 1e-5  # noqa: E731
    tune, test = out["seeds"]["tune"], out["seeds"]["test"]
    for part, seeds in (("tune", tune), ("test", test)):
        ref = out["reference"][part]
        assert [r["seed"] for r in ref] == list(seeds)
        for r in ref:
            assert close(r["return"], truth[r["seed"]]["ret"][-1]), (part, r["seed"])
    for t in out["tuning"]:
        k, s = t["knob"], t["summary"]
        assert s["crashed"] == sum(truth[x]["t_crit"] == k for x in tune), k
        assert close(s["return_mean"], np.mean([truth[x]["ret"][k] for x in tune])), k
    assert out["chosen"] == expected_choice(truth, tune)
    for r in out["test"]:
        assert close(r["return"], truth[r["seed"]]["ret"][out["chosen"]]), r["seed"]
        assert r["crashed"] == (truth[r["seed"]]["t_crit"] == out["chosen"]), r["seed"]
    for r in out["control"]:  # the same forced action at some step of that seed's episode
        possible = [truth[r["seed"]]["ret"][k] for k in range(MAX_STEPS)]
        assert any(close(r["return"], p) for p in possible), r["seed"]


@pytest.fixture(scope="module")
def study(world):
    env, policy = world
    return Study(env, env.default_params, policy, None, AtStep(), None, None, max_steps=MAX_STEPS, force=True)


def test_the_seeds_show_in_what_ran(truth):
    """The fake is seed-dependent, and the two seed sets pick different knobs: a leak cannot hide."""
    assert len({round(truth[s]["x0"], 6) for s in truth}) == len(truth)  # every start its own
    assert len({truth[s]["t_crit"] for s in truth}) >= 4
    modes = [Counter(truth[s]["t_crit"] for s in seeds).most_common(1)[0][0] for seeds in (SEEDS.tune, SEEDS.test)]
    assert expected_choice(truth, SEEDS.tune) != expected_choice(truth, SEEDS.test), modes


@pytest.mark.parametrize("together", [False, True])
def test_tuning_and_test_rows_come_from_their_own_seeds(study, truth, together):
    out = study.tune_and_test(lambda k: {"t": jnp.int32(k)}, GRID, SEEDS, budget=1, together=together)
    audit(out, truth)
    chosen = out["chosen"]
    assert Counter(truth[s]["t_crit"] for s in SEEDS.tune)[chosen] == max(
        Counter(truth[s]["t_crit"] for s in SEEDS.tune).values())  # the most common critical step of tuning


def _swap(src, dst):
    """Patch ``Study.run`` / ``run_grid`` so that a call for the seeds ``src`` runs ``dst``."""
    run, grid = Study.run, Study.run_grid

    def swap(seeds):
        return list(dst) if tuple(seeds) == tuple(src) else seeds

    return (lambda self, which, seeds, *a, **k: run(self, which, swap(seeds), *a, **k),
            lambda self, which, seeds, *a, **k: grid(self, which, swap(seeds), *a, **k))


@pytest.mark.parametrize("leak", ["tuning runs the test seeds", "testing runs the tuning seeds"])
@pytest.mark.parametrize("together", [False, True])
def test_a_leaking_study_is_caught(study, truth, monkeypatch, leak, together):
    src, dst = (SEEDS.tune, SEEDS.test) if leak.startswith("tuning") else (SEEDS.test, SEEDS.tune)
    run, grid = _swap(src, dst)
    monkeypatch.setattr(Study, "run", run)
    monkeypatch.setattr(Study, "run_grid", grid)
    out = study.tune_and_test(lambda k: {"t": jnp.int32(k)}, GRID, SEEDS, budget=1, together=together)
    assert out["seeds"] == {"tune": SEEDS.tune, "test": SEEDS.test}  # the labels look right
    with pytest.raises(AssertionError):
        audit(out, truth)


# ------------------------------------------------------------------- the verbs, on the keys they pass
def _spy(monkeypatch):
    """Replace the episode call under every ``Study`` with a recorder of the seeds its PRNG keys come
    from (``jax.random.key(s)`` holds ``s``), returning empty metrics: a verb then runs in moments."""
    from cpjax.attacks.episode import EpisodeMetrics

    assert int(np.asarray(jax.random.key_data(jax.random.key(10_003)))[-1]) == 10_003
    calls = []

    def call(self, which, args):
        seeds = tuple(int(s) for s in np.asarray(jax.random.key_data(args[0]))[:, -1])
        calls.append((which, seeds))
        b, z = len(seeds), jnp.zeros(len(seeds), jnp.int32)
        return EpisodeMetrics(ret=jnp.zeros(b), steps=z + 1, attacked=z, perturb_success=z, l2_sum=jnp.zeros(b),
                              linf_max=jnp.zeros(b), crashed=jnp.zeros(b, bool), first_attack=z - 1, invalid_obs=z)

    monkeypatch.setattr(Study, "_call", call)
    return calls


def _which_set(seeds, split):
    s = set(seeds)
    return "tune" if s <= set(split.tune) else "test" if s <= set(split.test) else "mixed"


def _sweep(tmp_path):
    from cpjax.protocol.sweep import SweepConfig, run_sweep

    cfg = SweepConfig(out=str(tmp_path), tune_seeds=3, test_seeds=3, budgets=(1,), deltas=(0.02, 1.0), max_steps=30,
                      cw_steps=5, cw_search=1, action_set_size=11, progress=False)
    run_sweep(cfg)
    return Seeds.split(3, 3), len(cfg.deltas)


def _check_sweep_calls(calls, split, n_values):
    seen = [(which, _which_set(seeds, split)) for which, seeds in calls]
    assert seen == [("none", "tune"), ("none", "test")] + [("attack", "tune")] * n_values + [
        ("attack", "test"), ("control", "test")], seen


def test_the_sweep_verb_tunes_on_the_tuning_keys_and_reports_the_test_keys(tmp_path, monkeypatch):
    calls = _spy(monkeypatch)
    split, n_values = _sweep(tmp_path)
    _check_sweep_calls(calls, split, n_values)


def test_the_sweep_verb_check_catches_a_leak(tmp_path, monkeypatch):
    calls = _spy(monkeypatch)
    run, grid = _swap(Seeds.split(3, 3).tune, Seeds.split(3, 3).test)  # tuning (and its reference) on test keys
    monkeypatch.setattr(Study, "run", run)
    monkeypatch.setattr(Study, "run_grid", grid)
    split, n_values = _sweep(tmp_path)
    with pytest.raises(AssertionError):
        _check_sweep_calls(calls, split, n_values)


def _baselines(tmp_path):
    from cpjax.studies.baselines import CompareBaselinesConfig, run_baselines

    cfg = CompareBaselinesConfig(env="driving", methods=("cp", "uniform", "fgsm_every_step"), tune_seeds=2,
                                 test_seeds=2, max_steps=20, deltas=(0.02, 1.0), ks=(5, 10), epss=(0.01,),
                                 cw_steps=2, cw_search=1, out=str(tmp_path), progress=False)
    run_baselines(cfg)
    return Seeds.split(2, 2), [2, 2, 1], [True, True, False]


def _check_baselines_calls(calls, split, grids, controls):
    seen = [(which, _which_set(seeds, split)) for which, seeds in calls]
    want = [("none", "tune"), ("none", "test")]
    for n_values, control in zip(grids, controls):
        want += [("attack", "tune")] * n_values + [("attack", "test")] + [("control", "test")] * control
    assert seen == want, seen


def test_the_baselines_verb_tunes_every_method_on_the_tuning_keys(tmp_path, monkeypatch):
    calls = _spy(monkeypatch)
    split, grids, controls = _baselines(tmp_path)
    _check_baselines_calls(calls, split, grids, controls)
    run, grid = _swap(split.tune, split.test)
    monkeypatch.setattr(Study, "run", run)
    monkeypatch.setattr(Study, "run_grid", grid)
    calls.clear()
    _baselines(tmp_path / "leaking")
    with pytest.raises(AssertionError):  # the same check catches a study that tunes on the test keys
        _check_baselines_calls(calls, split, grids, controls)
