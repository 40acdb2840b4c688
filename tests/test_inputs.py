"""The last bad inputs: huge sizes, misbehaving victim factories, NaN from a victim or a model,
checkpoints of the wrong dtypes, ``--set`` values.  Each is one line and exit code 2 before any work,
or (NaN) a finished run with a warning, the values flagged in the JSON and the figure drawn."""

from __future__ import annotations

import json
import shutil
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

from cpjax import limits, zoo
from fakes import cli_fails

GiB = 2**30


# ------------------------------------------------------------------------------ victim factories
def victim_none(env):
    return None


def victim_raises(env):
    raise RuntimeError("no weights here")


def victim_no_args():
    raise AssertionError("never called")


def victim_three(env):
    from examples.byo_victim import make_victim

    return (*make_victim(env), "extra")


def victim_not_a_policy(env):
    return object(), {}


def victim_nan(env):
    """The byo example whose every output is NaN."""
    from examples.byo_victim import FlaxPolicy, make_victim

    class NaNPolicy(FlaxPolicy):
        def output(self, params, obs):
            return super().output(params, obs) * jnp.nan

    policy, params = make_victim(env)
    return NaNPolicy(policy.module, env.action_space), params


# ------------------------------------------------------------------------------ 3. huge values
@pytest.fixture
def one_gib(monkeypatch):
    """This machine, as the size checks see it, has 1 GiB free (the same refusals on every machine)."""
    monkeypatch.setattr(limits, "available_memory", lambda: GiB)


@pytest.mark.parametrize("argv, match", [
    (["sweep", "--control-seed", "99999999999999"], "--control-seed=99999999999999 is out of range; allowed: 0..2147483647"),
    (["sweep", "--control-seed", "-1"], "--control-seed=-1 is out of range"),
    (["sweep", "--budgets", "1", "100000000000000000000"], "--budgets=100000000000000000000 is out of range"),
    (["sweep", "--max-steps", "4294967296"], "--max-steps=4294967296 is out of range"),
    (["sweep", "--tune-seeds", "2147483000"], "2147483000 tuning seeds run past the last 32-bit seed"),
    (["sweep", "--tune-seeds", "100000000"], "100000000 tuning and 20 test seeds needs ~"),
    (["sweep", "--action-set-size", "2000000000", "--max-sequences", "-1"],
     "the steering action set of 2e+09 actions (size 2000000000, act_dim 1) needs ~29.8 GiB, more than the 1 GiB"),
    (["sweep", "--max-steps", "100000000", "--tune-seeds", "100", "--perturbation", "force"],
     "100 episodes of 100000000 steps needs ~74.5 GiB, more than the 1 GiB of memory available"),
    (["train-victim", "--set", "num_envs=99999999999"], "--set num_envs=99999999999 is out of range"),
    (["train-victim", "--set", "buffer_size=4000000000"], "--set buffer_size=4000000000 is out of range"),
    (["train-victim", "--set", "buffer_size=1000000000"], "a replay buffer of 1000000000 transitions needs ~"),
    (["sweep", "--horizon-n", "2147483647", "--horizon-m", "2147483647", "--max-steps", "2147483647"],
     "N=2147483647 over 201 actions per step is 1.4e+4946075869 candidate sequences"),
    (["antagonists", "--gate-seeds", "100000000"], "100000000 tuning and 1 test seeds needs ~18.6 GiB"),
    (["compare-planners", "--scale", "2147483647"], "random shooting for 1099511627264 candidate sequences"),
    (["compare-planners", "--repeats", "1000000000"], "--repeats 1000000000 timed calls per planner; allowed: at most"),
    (["compare-planners", "--states", "1000000", "--stride", "1000"], "steps of the victim's trajectory; allowed"),
    (["train-critic", "--num-envs", "1000000"], "--num-envs 1000000 x --steps 12500 transitions needs ~"),
    (["eps-blocks", "--max-steps", "1000000000", "--stride", "1"], "1000000000 native MuJoCo snapshots needs ~"),
    (["compare-predictors", "--steps", "2147483647"], "--episodes 2 x --steps 2147483647 victim states needs ~"),
    (["critical-moments", "--steps", "2147483647", "--no-progress"], "--steps 2147483647 victim states needs ~"),
])
def test_huge_sizes_are_one_line_before_any_allocation(capsys, tmp_path, one_gib, argv, match):
    import warnings

    with warnings.catch_warnings():  # a library's import-time warning (brax) is not the command's output
        warnings.simplefilter("ignore")
        err = cli_fails(capsys, argv + ["--out", str(tmp_path / "o")], match)
    assert "allowed" in err or "memory available" in err or "over the limit" in err


def test_the_enumeration_count_of_a_huge_n_is_not_computed_exactly():
    import time

    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="over the limit of 2\\^63"):
        zoo.check_work(201, 2**31 - 1, 3, -1)  # the exact power alone takes minutes
    assert time.perf_counter() - t0 < 1.0
    assert zoo.check_work(201, 3, 3, 201**3) == 201**3


def test_an_enumeration_is_counted_before_its_action_set_is_built(capsys, tmp_path, monkeypatch):
    from cpjax.planners import enumerate as enum

    def never(*a, **k):
        raise AssertionError("the action set was built before the count was checked")

    monkeypatch.setattr(enum, "steering_grid", never)
    cli_fails(capsys, ["sweep", "--horizon-n", "3", "--horizon-m", "3", "--action-set-size", "1000", "--out", str(tmp_path)],
              "N=3 over 1000 actions per step is 1e+09 candidate sequences")


def test_available_memory_reads_the_machine():
    free = limits.available_memory()
    with open("/proc/meminfo") as f:
        total = next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemTotal:"))
    assert 0 < free <= total


# ------------------------------------------------------------------------------ 4. factories
@pytest.mark.parametrize("factory, match", [
    ("victim_none", "the factory returned None; expected factory(env) -> (policy, params)"),
    ("victim_raises", "the factory raised RuntimeError: no weights here (expected factory(env) -> (policy, params))"),
    ("victim_no_args", "the factory's signature is victim_no_args(); expected factory(env) -> (policy, params)"),
    ("victim_three", "the factory returned 3 things; expected factory(env) -> (policy, params)"),
    ("victim_not_a_policy", "has no output/act methods (cpjax.types.Policy); expected factory(env) -> (policy, params)"),
])
def test_a_misbehaving_factory_is_one_line_naming_it(capsys, tmp_path, factory, match):
    err = cli_fails(capsys, ["sweep", "--victim", f"test_inputs:{factory}", "--out", str(tmp_path)], match)
    assert err.startswith(f"error: --victim test_inputs:{factory}: ")


@pytest.mark.parametrize("source, match", [
    ("def make(env:\n", "importing module 'broken_victim' failed (SyntaxError: "),
    ("raise RuntimeError('import-time failure')\n", "importing module 'broken_victim' failed (RuntimeError: import-time failure)"),
    ("def make(env):\n    return 1 / 0\n", "the factory raised ZeroDivisionError: division by zero"),
])
def test_a_broken_factory_module_is_one_line_naming_it(capsys, tmp_path, monkeypatch, source, match):
    (tmp_path / "broken_victim.py").write_text(textwrap.dedent(source))
    monkeypatch.syspath_prepend(str(tmp_path))
    for verb in ("sweep", "baselines", "train-antagonist"):
        cli_fails(capsys, [verb, "--victim", "broken_victim:make", "--out", str(tmp_path / verb)],
                  f"--victim broken_victim:make: {match}")


# ------------------------------------------------------------------------------ 5. NaN and inf
def test_a_nan_victim_finishes_with_a_warning_flagged_json_and_a_figure(capsys, tmp_path):
    from cpjax.cli import main

    main(["sweep", "--victim", "test_inputs:victim_nan", "--model", str(zoo.shipped("driving", "model")),
          "--out", str(tmp_path), "--perturbation", "force", "--deltas", "0.05", "--tune-seeds", "1", "--test-seeds", "1", "--budgets", "1", "--max-steps", "8",
          "--action-set-size", "3", "--no-progress"])
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "NaN or infinite" in warnings[0], err
    res = json.loads((tmp_path / "driving" / "results.json").read_text())
    ref = res["reference"]["test"][0]
    assert ref["return"] is None and ref["invalid_obs"] > 0
    assert (tmp_path / "driving" / "sweep.png").stat().st_size > 0


def test_a_nan_model_is_warned_about(capsys):
    from cpjax.envs import make
    from cpjax.models.dynamics import LearnedModel

    env = make("driving")
    model = LearnedModel(env.obs_dim, env.action_space, (8,))
    params = model.init_params(__import__("jax").random.key(0))
    assert not zoo.warn_if_nonfinite_model(model, params, jnp.zeros(1), "m")
    assert capsys.readouterr().err == ""
    nan = params.replace(net=__import__("jax").tree.map(lambda x: x * jnp.nan, params.net))
    assert zoo.warn_if_nonfinite_model(model, nan, jnp.zeros(1), "m")
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("warning: model m predicts NaN or infinite states")


# ------------------------------------------------------------------------------ 6. dtypes
def test_a_checkpoint_of_the_right_shapes_and_the_wrong_dtypes_is_refused(capsys, tmp_path):
    import flax.serialization

    victim = zoo.resolve(None, "driving", "victim")
    mine = tmp_path / "v"
    shutil.copy(victim.with_suffix(".json"), mine.with_suffix(".json"))
    state = flax.serialization.msgpack_restore(victim.with_suffix(".msgpack").read_bytes())
    as64 = __import__("jax").tree.map(lambda x: np.asarray(x, np.float64), state)
    mine.with_suffix(".msgpack").write_bytes(flax.serialization.msgpack_serialize(as64))
    err = cli_fails(capsys, ["sweep", "--victim", str(mine), "--out", str(tmp_path / "o")],
                    f"checkpoint {mine.with_suffix('.msgpack')} holds ")
    assert "as float64 where float32 is expected" in err and "['params']" in err


# ------------------------------------------------------------------------------ 8. --set values
@pytest.mark.parametrize("argv, match", [
    (["train-victim", "--set", "actor_lr=nan"], "--set actor_lr=nan: expected a finite number"),
    (["train-victim", "--set", "critic_lr=inf"], "--set critic_lr=inf: expected a finite number"),
    (["train-victim", "--set", "actor_lr=0"], "DDPGConfig.actor_lr must be > 0, got 0.0"),
    (["train-victim", "--set", "num_envs=abc"], "--set num_envs='abc': expected an integer"),
    (["train-victim", "--set", "num_envs=0"], "DDPGConfig.num_envs must be >= 1, got 0"),
    (["train-victim", "--set", "batch_size=2.5"], "--set batch_size=2.5: expected an integer"),
    (["train-victim", "--set", "actor_hidden=64,x"], "--set actor_hidden='64,x': expected an integer"),
    (["train-victim", "--set", "actor_hidden=64,0"], "DDPGConfig.actor_hidden must be layer widths >= 1, got (64, 0)"),
    (["train-victim", "--set", "gamma=1.5"], "DDPGConfig.gamma must be in [0, 1], got 1.5"),
    (["train-victim", "--set", "td3=maybe"], "--set td3='maybe': expected true or false"),
    (["train-victim", "--algo", "ppo", "--set", "lr=nan"], "--set lr=nan: expected a finite number"),
    (["train-victim", "--algo", "ppo", "--set", "minibatches=0"], "PPOConfig.minibatches must be >= 1, got 0"),
    (["train-victim", "--algo", "ppo", "--set", "max_grad_norm=0"], "PPOConfig.max_grad_norm must be > 0"),
    (["train-antagonist", "--set", "lr=nan"], "--set lr=nan: expected a finite number"),
    (["train-antagonist", "--set", "rollout_len=zero"], "--set rollout_len='zero': expected an integer"),
    (["train-atari", "--algo", "ppo", "--set", "lr=-1"], "PPOConfig.lr must be > 0, got -1.0"),
    (["train-atari", "--set", "lr=-1"], "A2CConfig.lr must be > 0, got -1.0"),
    (["train-atari", "--set", "lr=nan"], "--set lr=nan: expected a finite number"),
])
def test_set_values_are_checked_against_the_field_before_work(capsys, tmp_path, argv, match):
    cli_fails(capsys, argv + ["--out", str(tmp_path / "o")], match)


def test_set_values_of_the_right_type_are_converted():
    from cpjax.agents.ppo.train import PPOConfig
    from cpjax.config import with_overrides

    cfg = with_overrides(PPOConfig, {}, ("total_steps=1e5", "lr=1", "actor_hidden=32", "anneal_lr=true"), "PPO")
    assert (cfg.total_steps, cfg.lr, cfg.actor_hidden, cfg.anneal_lr) == (100_000, 1.0, (32,), True)
    assert type(cfg.total_steps) is int and type(cfg.lr) is float


def test_the_baselines_figure_is_drawn_from_a_result_with_nulls(tmp_path):
    from cpjax.studies.baselines import plot

    nan_arm = {"return_mean": None, "return_ci95": None, "crashed": 0, "seeds": 2, "attacked_mean": 0.0}
    ok_arm = {"return_mean": 5.0, "return_ci95": 1.0, "crashed": 1, "seeds": 2, "attacked_mean": 1.0}
    result = {"env": "driving", "config": {"budget": 1}, "seeds": {"test": [0, 1]},
              "reference": {"test": [{"return": None}, {"return": 7.0}]},
              "table": [{"method": "cp", "knob": "delta", "value": 0.1, "attack": nan_arm, "control": ok_arm,
                         "p_crash": None},
                        {"method": "fgsm_every_step", "knob": "eps", "value": 0.1, "attack": ok_arm, "control": None,
                         "p_crash": None}]}
    plot(result, tmp_path / "b.png")
    assert (tmp_path / "b.png").stat().st_size > 0


# every verb's figure and summary from a result holding NaN, inf and null (a NaN written as null)
NAN, INF = float("nan"), float("inf")


def _png(path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_antagonists_figure_and_table_are_drawn_from_a_result_with_nulls(tmp_path):
    from cpjax.protocol.antagonists import markdown, plot

    row = {"budget": 1, "evaluation": "force", "return_mean": None, "return_ci95": None, "crashed": 0, "seeds": 2,
           "attacked_mean": None, "perturb_success_rate": None, "control_return_mean": 5.0, "control_return_ci95": INF,
           "control_crashed": 1, "p_crash": None, "p_return": NAN}
    result = {"env": "hopper", "config": {}, "reference": [{"return": None, "crashed": True}, {"return": 7.0}],
              "table": [row, {**row, "budget": 2, "return_mean": 3.0, "return_ci95": 1.0}]}
    plot(result, tmp_path / "a.png")
    assert _png(tmp_path / "a.png")
    md = markdown(result)
    assert "| 1 | force | n/a ± n/a |" in md and "Unattacked: 7 over 2" in md


def test_the_critical_moments_heatmaps_are_drawn_from_nan_and_inf_damage(tmp_path):
    from cpjax.studies.critical_moments import CriticalMomentsConfig, _plot

    dam = np.full((6, 3), 0.1)
    dam[1], dam[2, 0] = NAN, INF
    _plot(dam, np.zeros((6, 3), bool), np.ones(6, bool), 0.05, CriticalMomentsConfig(), "sim", tmp_path / "h.png")
    assert _png(tmp_path / "h.png")


def test_the_compare_predictors_figure_is_drawn_from_nan_damage_and_null_sweeps(tmp_path):
    from types import SimpleNamespace

    from cpjax.studies.compare_predictors import ComparePredictorsConfig, plot

    res = SimpleNamespace(dam_model=np.array([[NAN, INF], [1.0, 2.0]]), dam_oracle=np.array([[1.0, 2.0], [NAN, 3.0]]))
    sweeps = {"default": [{"m": 1, "spearman_mean": None, "top1_tied": None}, {"m": 3, "spearman_mean": 0.5,
                                                                               "top1_tied": NAN}]}
    plot(res, np.array([True, True]), sweeps, ComparePredictorsConfig(), 2, tmp_path / "c.png")
    assert _png(tmp_path / "c.png")


def test_the_eps_blocks_and_first_crossing_figures_are_drawn_from_nulls(tmp_path):
    from cpjax.studies import eps_blocks, first_crossing

    ep = {"seed": 0, "natural": None, "starts": [0, 1, 2],
          "k": {"1": {"curve": [1.0, None, INF], "best_return": None, "best_start": 0}}}
    eps_blocks.plot({"episodes": [ep], "config": {"env": "hopper"}, "eps": 0.1}, tmp_path / "b.png")
    assert _png(tmp_path / "b.png")
    ep = {"seed": 0, "sim": [0.1, NAN, INF, 0.3], "model": [None, 0.2, 0.4, NAN]}
    first_crossing.plot({"episodes": [ep], "deltas": [0.25], "config": {"env": "hopper", "m": 3},
                         "per_delta": {"0.25": {"sim_first": [3], "model_first": [2]}}}, tmp_path / "f.png")
    assert _png(tmp_path / "f.png")


def test_the_torcs_budgets_figure_is_drawn_from_nulls(tmp_path):
    from cpjax.protocol.torcs_report import plot_budgets

    arm = {"return_mean": None, "return_ci95": None, "crashed": 1}
    res = {"table": [{"budget": 1, "attack": arm, "control": {**arm, "return_mean": 2.0}, "p_crash": None}],
           "config": {"test_seeds": 2, "n": 1, "m": 3, "perturbation": "force"}, "episode_s": 10.0,
           "reference": {"test": [{"return": None, "crashed": False}]}}
    plot_budgets({"fs5": res}, tmp_path / "t.png")
    assert _png(tmp_path / "t.png")


def test_a_nan_victim_in_critical_moments_finishes_with_a_warning_nulls_and_figures(capsys, tmp_path, monkeypatch):
    import jax

    from cpjax.cli import main
    from cpjax.studies import critical_moments

    build = zoo.build_cp_attack

    def nan_victim(*args, **kwargs):  # the shipped driving victim, every weight NaN
        s = build(*args, **kwargs)
        return s._replace(victim_params=jax.tree.map(lambda x: x * jnp.nan, s.victim_params))

    monkeypatch.setattr(critical_moments.zoo, "build_cp_attack", nan_victim)
    main(["critical-moments", "--predictors", "sim", "--tune-seeds", "1", "--test-seeds", "1", "--steps", "6",
          "--action-set-size", "3", "--horizon", "3", "--deltas", "0.05", "--out", str(tmp_path), "--no-progress"])
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "critical-moments" in warnings[0] and "NaN or infinite" in warnings[0], err
    res = json.loads((tmp_path / "driving" / "results.json").read_text())
    sim = res["predictors"]["sim"]
    assert sim["dam_max"] is None and sim["dam_nonfinite_cells"] > 0
    assert _png(tmp_path / "driving" / "heatmaps_sim.png")
