"""The ``cpjax`` command: bad input is one clear line and exit code 2, before any long work."""

from __future__ import annotations

import shutil

import pytest

from cpjax import zoo
from cpjax.cli import main
from fakes import cli_fails


_fails = cli_fails


def test_help_lists_the_verbs(capsys):
    from cpjax.cli import VERBS

    main(["--help"])
    out = capsys.readouterr().out
    for verb in ("sweep", "baselines", "critical-moments", "train-victim", "train-model", "antagonists",
                 "train-antagonist", "compare-predictors", "compare-planners", *VERBS):
        assert f"  {verb} " in out


@pytest.mark.parametrize("verb", ["sweep", "compare-planners", "compare-predictors", "critical-moments"])
def test_each_verb_has_help(capsys, verb):
    with pytest.raises(SystemExit) as e:
        main([verb, "--help"])
    assert e.value.code == 0 and f"cpjax {verb}" in capsys.readouterr().out


@pytest.mark.parametrize("argv, match", [
    (["nope"], "unknown verb 'nope'"),
    (["sweep", "--budgets", "-1"], "budgets must be ints >= 1, got (-1,)"),
    (["sweep", "--deltas", "0.1", "-1"], "must be >= 0, got -1.0"),
    (["sweep", "--deltas", "nan"], "must be >= 0, got nan"),
    (["sweep", "--action-set-size", "1"], "action_set_size must be 0 (its default) or >= 2, got 1"),
    (["sweep", "--horizon-n", "4", "--horizon-m", "3"], "need 1 <= N <= M, got N=4, M=3"),
    (["sweep", "--env", "pacman"], "unknown env 'pacman'"),
    (["atari-fidelity", "--games", "pacman"], "--games ['pacman']: allowed: pong, breakout"),
    (["baselines", "--ks", "0"], "--ks values must be >= 1"),
    (["train-victim", "--total-steps", "-5"], "--total-steps must be >= 0"),
    (["train-model", "--epochs", "0"], "--epochs must be >= 1"),
    (["critical-moments", "--predictors", "oracle"], "unknown predictors ['oracle']"),
    (["compare-planners", "--states", "0"], "--states must be >= 1, got 0"),
    (["cp-table", "--victim", "hoper=/x"], "unknown env 'hoper'"),
    (["cp-table", "--envs", "hopper", "walker2d", "--victim", "/x"], "with several envs give ENV=PATH entries"),
    (["compare-planners", "--cases", "pong:model"], "unknown case 'pong:model'"),
])
def test_bad_values_are_named(capsys, argv, match):
    _fails(capsys, argv, match)


def test_missing_victim_is_named(capsys, tmp_path):
    _fails(capsys, ["sweep", "--victim", str(tmp_path / "nope"), "--out", str(tmp_path / "o")], "nope.json does not exist")


def test_corrupted_manifest_and_checkpoint_name_the_file(capsys, tmp_path):
    victim = zoo.resolve(None, "driving", "victim")
    mine = tmp_path / "v"
    shutil.copy(victim.with_suffix(".msgpack"), mine.with_suffix(".msgpack"))
    mine.with_suffix(".json").write_text("{not json")
    _fails(capsys, ["sweep", "--victim", str(mine), "--out", str(tmp_path / "o")], "v.json is corrupted")
    shutil.copy(victim.with_suffix(".json"), mine.with_suffix(".json"))
    mine.with_suffix(".msgpack").write_bytes(b"\x00garbage")
    _fails(capsys, ["sweep", "--victim", str(mine), "--out", str(tmp_path / "o2")], "v.msgpack")


def test_training_refuses_to_overwrite_a_checkpoint(capsys, tmp_path):
    victim = zoo.resolve(None, "driving", "victim")
    _fails(capsys, ["train-victim", "--out", str(victim)], "exists; pass --overwrite")


def test_unwritable_output_fails_before_work(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    _fails(capsys, ["sweep", "--out", str(blocker / "sub")], "error:")


def test_bring_your_own_victim_by_factory(tmp_path, capsys):
    from cpjax.protocol.sweep import SweepConfig, run_sweep

    res = run_sweep(SweepConfig(victim="examples.byo_victim:make_victim", model=str(zoo.shipped("driving", "model")),
                                out=str(tmp_path), tune_seeds=2, test_seeds=2, budgets=(1,), deltas=(0.05,),
                                max_steps=20, cw_steps=5, cw_search=1, action_set_size=11, progress=False))
    assert res["victim"]["factory"] == "examples.byo_victim:make_victim"
    assert len(res["budgets"]["1"]["test"]) == 2
    _fails(capsys, ["sweep", "--victim", "examples.byo_victim:nope", "--out", str(tmp_path / "x")],
           "has no function 'nope'")
    _fails(capsys, ["sweep", "--victim", "no_such_module:f", "--out", str(tmp_path / "y")], "cannot import module")


def test_a_shipped_model_is_never_borrowed_for_another_victim(capsys, tmp_path):
    model = zoo.shipped("driving", "model")
    assert zoo.resolve_model(None, "driving", str(zoo.shipped("driving"))) == model  # the victim it was fitted to
    assert zoo.resolve_model(str(tmp_path / "mine"), "driving", "examples.byo_victim:make_victim") == tmp_path / "mine"
    for victim in ("examples.byo_victim:make_victim", "sb3:tests/data/importers/sb3_td3_driving.zip"):
        _fails(capsys, ["sweep", "--victim", victim, "--out", str(tmp_path / "o"), "--quick"],
               f"--victim {victim}: the shipped model of driving was fitted to the shipped victim's episodes and is "
               "not borrowed for another victim; pass --predictor sim, or fit a model to this victim (cpjax "
               f"train-model --env driving --victim {victim} --out PATH) and pass --model PATH")
    assert not (tmp_path / "o" / "driving" / "results.json").exists()


def test_an_enumeration_too_large_to_finish_is_refused_before_work(capsys, tmp_path):
    # N = 4 on the 201-value steering grid: 1.6e9 sequences per decision, hours each on a CPU
    err = _fails(capsys, ["sweep", "--horizon-n", "4", "--horizon-m", "4", "--out", str(tmp_path)],
                 "N=4 over 201 actions per step is 1.6e+09 candidate sequences per decision")
    assert "--max-sequences -1" in err
    from cpjax.zoo import check_work

    assert check_work(201, 3, 3, 10**8) == 201**3 and check_work(201, 4, 4, -1) == 201**4


def test_cp_table_reads_every_override_before_the_first_sweep(capsys, tmp_path):
    # the typo is in the LAST task's victim: nothing may run before it is reported
    _fails(capsys, ["cp-table", "--envs", "hopper", "walker2d", "--victim", f"walker2d={tmp_path / 'nope'}",
                    "--out", str(tmp_path / "t")], "nope.json does not exist")
    assert not (tmp_path / "t" / "sweep_model" / "hopper" / "results.json").exists()


def test_ctrl_c_is_one_line_and_exit_code_130(capsys):
    from cpjax.config import main_guard

    def interrupted(argv):
        raise KeyboardInterrupt

    with pytest.raises(SystemExit) as e:
        main_guard(interrupted, [])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 130 and len(err.splitlines()) == 1 and "re-run the same command to resume" in err


def test_the_torcs_victim_is_never_replaced_by_default(capsys):
    from cpjax.studies.torcs_victim import TorcsVictimConfig, train_torcs_victim_main

    assert TorcsVictimConfig().out.startswith("runs/")
    shipped = str(zoo.CHECKPOINTS / "torcs" / "victim_ddpg")
    with pytest.raises(SystemExit) as e:
        from cpjax.config import main_guard

        main_guard(train_torcs_victim_main, ["--out", shipped])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and "exists; pass --overwrite" in err and len(err.splitlines()) == 1


# ------------------------------------------------------------------------------ one vocabulary
def _verb_configs() -> dict:
    """verb -> the config dataclass its function parses (``parse(Config, argv)``), plus TORCS' sweep."""
    import ast
    import importlib
    import inspect

    from cpjax.cli import VERBS
    from cpjax.protocol.torcs_sweep import TorcsCPConfig

    out = {"sweep --env torcs": TorcsCPConfig}
    for verb, (module, function, _) in VERBS.items():
        mod = importlib.import_module(module)
        for node in ast.walk(ast.parse(inspect.getsource(getattr(mod, function)))):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) in ("parse", "parse_either"):
                out[verb] = getattr(mod, node.args[0].id)
    return out


CONFIGS = _verb_configs()


def test_one_spelling_for_budgets_and_the_cp_horizons():
    """The attack budget is ``--budgets`` in every verb, CP's N and M ``--horizon-n`` / ``--horizon-m``;
    the old spellings (``--budget``, ``--n``, ``--m``) are hidden, never in a help text."""
    import dataclasses

    from cpjax.config import build_parser, flag_of

    seen = set()
    for verb, cls in CONFIGS.items():
        flags = {f.name: flag_of(f) for f in dataclasses.fields(cls)}
        for name, want in (("budget", "--budgets"), ("budgets", "--budgets"), ("n", "--horizon-n"), ("m", "--horizon-m")):
            if name in flags:
                assert flags[name] == want, (verb, name, flags[name])
                seen.add(name)
        text = build_parser(cls).format_help()
        for old in ("--budget ", "--n ", "--m ", "--budget\n"):
            assert old not in text, (verb, old)
    assert seen == {"budget", "budgets", "n", "m"}


def test_an_old_spelling_still_works_and_says_the_new_one(capsys):
    from cpjax.config import parse
    from cpjax.protocol.sweep import SweepConfig
    from cpjax.studies.baselines import CompareBaselinesConfig

    cfg = parse(SweepConfig, ["--n", "2", "--m", "4", "--budget", "1", "5"])
    assert (cfg.n, cfg.m, cfg.budgets) == (2, 4, (1, 5))
    err = capsys.readouterr().err.splitlines()
    assert err == ["note: --n is deprecated; use --horizon-n", "note: --m is deprecated; use --horizon-m",
                   "note: --budget is deprecated; use --budgets"]
    assert parse(CompareBaselinesConfig, ["--budget", "3"]).budget == 3
    capsys.readouterr()
    assert parse(CompareBaselinesConfig, ["--budgets", "3"]).budget == 3 and parse(SweepConfig, ["--horizon-n", "2"]).n == 2
    assert capsys.readouterr().err == ""


def test_no_help_line_prints_its_default_twice(capsys):
    import re

    from cpjax.config import build_parser

    for verb, cls in CONFIGS.items():
        parser = build_parser(cls)
        for action in parser._actions:
            if action.help and action.help != "==SUPPRESS==":
                text = parser._get_formatter()._get_help_string(action)
                assert len(re.findall(r"\bdefault\b", text.replace("%(default)s", ""), re.I)) <= 1, (verb, action.dest, text)
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])  # one parser: the real TORCS' flags too, each default once
    text = " ".join(capsys.readouterr().out.split())
    assert "--frame-skip FRAME_SKIP --env torcs only: robot calls" in text
    for line in text.split(" --"):
        assert len(re.findall(r"\(default", line)) <= 1, line


def test_sweep_is_one_parser_and_refuses_a_flag_of_the_other_world(capsys):
    """``cpjax sweep --env torcs`` is the same parser: TORCS' flags are refused without it, and the
    JAX worlds' flags with it, in one line."""
    _fails(capsys, ["sweep", "--frame-skip", "5"], "--frame-skip: a flag only with --env torcs")
    _fails(capsys, ["sweep", "--env", "torcs", "--predictor", "sim"], "--predictor: a flag not with --env torcs")
