"""What a run folder promises: a resume sees every change of what determines its numbers (the
victim's code and outputs, every identity field), damaged files are one line, and nothing committed
is replaced or cut without a word."""

from __future__ import annotations

import dataclasses
import json
import sys

import pytest

from fakes import cli_fails
from cpjax import zoo
from cpjax.protocol.runs import RunMismatch

FACTORY = '''
import json
from pathlib import Path

import jax.numpy as jnp

from {pkg}.gains import GAIN


class Linear:
    def __init__(self, action_space, scale):
        self.action_space, self.scale = action_space, scale

    def output(self, params, obs):
        return jnp.tanh(self.scale * (GAIN * obs[:1] + params["bias"]))

    def act(self, params, obs):
        return self.output(params, obs)


def make(env):
    w = json.loads((Path(__file__).parent / "weights.json").read_text())
    return Linear(env.action_space, w["scale"]), {{"bias": jnp.full((1,), w["bias"], jnp.float32)}}
'''


@pytest.fixture
def factory_pkg(tmp_path, monkeypatch):
    """A user package whose factory imports a helper module and reads a weights file."""
    pkg = f"victimpkg_{tmp_path.name.replace('-', '_')}"
    root = tmp_path / "src" / pkg
    root.mkdir(parents=True)
    (root / "__init__.py").write_text("")
    (root / "gains.py").write_text("GAIN = -2.0\n")
    (root / "factory.py").write_text(FACTORY.format(pkg=pkg))
    (root / "weights.json").write_text(json.dumps({"bias": 0.0, "scale": 1.0}))
    monkeypatch.syspath_prepend(str(tmp_path / "src"))
    yield root, f"{pkg}.factory:make"
    for name in [m for m in sys.modules if m.startswith(pkg)]:
        del sys.modules[name]


def test_a_factory_victims_digest_follows_its_imported_modules_and_its_outputs(factory_pkg):
    root, spec = factory_pkg
    d0 = zoo.victim_digest(spec, "driving")
    assert zoo.victim_digest(spec, "driving") == d0  # deterministic
    assert [n for n, _ in zoo.module_tree(sys.modules[spec.split(":")[0]])] == [
        f"{root.name}", f"{root.name}.factory", f"{root.name}.gains"]
    (root / "gains.py").write_text("GAIN = -2.5\n")  # a module the factory imports, not its own file
    assert zoo.victim_digest(spec, "driving") != d0
    (root / "gains.py").write_text("GAIN = -2.0\n")
    assert zoo.victim_digest(spec, "driving") == d0
    (root / "weights.json").write_text(json.dumps({"bias": 0.0, "scale": 3.0}))  # same code and params, other outputs
    assert zoo.victim_digest(spec, "driving") != d0
    (root / "weights.json").write_text(json.dumps({"bias": 0.1, "scale": 1.0}))  # other params
    assert zoo.victim_digest(spec, "driving") != d0


def test_a_resume_after_editing_a_module_the_factory_imports_is_refused(factory_pkg, tmp_path, capsys):
    from cpjax.protocol.sweep import SweepConfig, run_identity

    root, spec = factory_pkg
    args = ["--victim", spec, "--out", str(tmp_path / "out"), "--quick", "--deltas", "1.0"]
    cfg = SweepConfig(victim=spec, out=str(tmp_path / "out"), quick=True, deltas=(1.0,)).effective()
    (tmp_path / "out" / "driving").mkdir(parents=True)
    (tmp_path / "out" / "driving" / "results.json").write_text(json.dumps({"identity": run_identity(cfg)}))
    (root / "gains.py").write_text("GAIN = -2.5\n")
    cli_fails(capsys, ["sweep", *args], "victim_sha256")


@pytest.mark.parametrize("content, what", [("{\"identity\": ", "not JSON"), ("[1, 2]", "not a results file"),
                                           ("\"text\"", "not a results file"),
                                           ("{\"identity\": [1]}", "'identity' is a JSON list, not an object")])
@pytest.mark.parametrize("verb, args, where", [
    ("sweep", ["--quick"], "driving/results.json"),
    ("antagonists", ["--env", "driving", "--eval-only"], "driving/results.json"),
    ("eps-blocks", [], "hopper/results.json"),
    ("eps-table", ["--envs", "hopper", "--no-critic-attack"], "results.json"),
])
def test_a_damaged_results_file_is_one_line_naming_it(tmp_path, capsys, verb, args, where, content, what):
    path = tmp_path / where
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(content)
    err = cli_fails(capsys, [verb, *args, "--out", str(tmp_path)], str(path))
    assert what in err


@pytest.mark.parametrize("content, what", [("{\"chunks\": [", "partial.json is damaged"),
                                           ("{\"identity\": {}, \"chunks\": []}", "'chunks' is a JSON list")])
def test_a_damaged_partial_file_is_one_line_naming_it(tmp_path, content, what):
    from cpjax.protocol.eps_task import ChunkCache

    (tmp_path / "partial.json").write_text(content)
    with pytest.raises(RunMismatch, match=what):
        ChunkCache(tmp_path / "partial.json", {})


def test_sweep_quick_has_its_own_default_folder(tmp_path):
    from cpjax.protocol.sweep import SweepConfig, prepare_output, run_identity

    full, quick = SweepConfig().effective(), SweepConfig(quick=True).effective()
    assert full.out == "runs/sweep_delta" and quick.out == "runs/sweep_delta_quick"
    assert SweepConfig(quick=True, out=str(tmp_path)).effective().out == str(tmp_path)  # --out is kept
    # the main job's folder holds a full run: a quick one in its own default folder starts, never refuses
    full, quick = (dataclasses.replace(c, out=str(tmp_path / c.out)) for c in (full, quick))
    (tmp_path / full.out / "driving").mkdir(parents=True)
    (tmp_path / full.out / "driving" / "results.json").write_text(json.dumps({"identity": run_identity(full)}))
    with pytest.raises(RunMismatch):
        prepare_output(dataclasses.replace(full, tune_seeds=3, test_seeds=3))
    assert prepare_output(quick)[1] is None



def test_the_control_seed_moves_the_control_and_nothing_else():
    """``tune_and_test``: two control seeds give the same attack rows and other control rows."""
    import jax.numpy as jnp

    from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint
    from cpjax.models.dynamics import SimulatorPredictor
    from cpjax.planners.enumerate import Enumerate, grid_actions
    from cpjax.protocol.study import Seeds, Study
    from fakes import CliffEnv, ZeroPolicy, divergence_x

    env = CliffEnv()
    policy = ZeroPolicy(env.action_space)
    cp = CriticalPoint(CPConfig(horizon_n=1, horizon_m=2), SimulatorPredictor(env), policy, divergence_x,
                       Enumerate(grid_actions(env.action_space, 3), horizon=1))
    study = Study(env, env.default_params, policy, None, cp, None, None, max_steps=12, force=True)
    knob = lambda d: CPParams(jnp.float32(d), env.default_params)  # noqa: E731
    seeds = Seeds.split(2, 6)
    a, b = (study.tune_and_test(knob, [0.05], seeds, budget=1, control_seed=s) for s in (0, 1))
    assert a["test"] == b["test"] and all(r["attacked"] == 1 for r in a["test"])
    assert [r["attacked"] for r in a["control"]] == [r["attacked"] for r in b["control"]]  # matched counts
    assert [r["first_attack"] for r in a["control"]] != [r["first_attack"] for r in b["control"]]


def test_sweep_hands_its_control_seed_to_the_protocol(tmp_path, monkeypatch):
    """``sweep --control-seed`` reaches ``tune_and_test`` (which the test above shows moves the control)."""
    from cpjax.protocol import study as protocol
    from cpjax.protocol.sweep import SweepConfig, run_sweep

    class Stop(Exception):
        pass

    seen = []

    def spy(self, *args, **kw):
        seen.append(kw.get("control_seed", 0))
        raise Stop

    monkeypatch.setattr(protocol.Study, "reference", lambda self, seeds: [])
    monkeypatch.setattr(protocol.Study, "tune_and_test", spy)
    with pytest.raises(Stop):
        run_sweep(SweepConfig(out=str(tmp_path), quick=True, control_seed=7, progress=False, frames=False))
    assert seen == [7]


def _sweep_result(env, ret):
    arm = lambda r: {"return_mean": r, "crashed": 0, "attacked_mean": 1.0}  # noqa: E731
    test = [{"seed": 0, "return": ret, "attacked": 1, "crashed": False, "linf_max": 0.5}]
    return {"config": {"env": env}, "identity": {"victim_sha256": "abc"}, "device": "cpu",
            "reference": {"test": [{"seed": 0, "return": 1000.0, "crashed": False}]},
            "budgets": {"1": {"chosen": 0.1, "test": test, "comparison": {
                "attack": arm(ret), "control": arm(900.0), "crash_test": {"p_greater": 0.5},
                "return_test": {"p_greater": 0.5}}}}}


def test_collecting_part_of_a_table_keeps_the_rows_it_did_not_recompute(tmp_path, capsys):
    """``cp-table --collect-only`` over fewer tasks than the table holds: the other rows stay (and are
    named); a table of another configuration is refused, or replaced with ``--overwrite``."""
    from cpjax.studies import cp_mujoco_table as t

    for env, ret in (("hopper", 500.0), ("walker2d", 600.0)):
        d = tmp_path / "sweep_model" / env
        d.mkdir(parents=True)
        (d / "results.json").write_text(json.dumps(_sweep_result(env, ret)))
    base = ["--predictors", "model", "--collect-only", "--out", str(tmp_path)]
    full = t.table_main(["--envs", "hopper", "walker2d", *base])
    assert [(r["env"], r["attack_return"]) for r in full["rows"]] == [("hopper", 500.0), ("walker2d", 600.0)]
    (tmp_path / "sweep_model" / "hopper" / "results.json").write_text(json.dumps(_sweep_result("hopper", 400.0)))
    part = t.table_main(["--envs", "hopper", *base])
    assert "kept from the earlier" in capsys.readouterr().out
    assert [(r["env"], r["attack_return"]) for r in part["rows"]] == [("hopper", 400.0), ("walker2d", 600.0)]
    assert json.loads((tmp_path / "table.json").read_text())["rows"] == part["rows"]
    assert part["config"]["envs"] == ["hopper", "walker2d"]
    # another configuration's rows are neither dropped nor mixed in: one line; --overwrite replaces
    cli_fails(capsys, ["cp-table", "--envs", "hopper", "--tune-seeds", "5", *base], "another configuration")
    assert len(json.loads((tmp_path / "table.json").read_text())["rows"]) == 2
    (tmp_path / "table.json").write_text("[]")
    cli_fails(capsys, ["cp-table", "--envs", "hopper", *base], "table.json is not a table file")
    alone = t.table_main(["--envs", "hopper", "--tune-seeds", "5", "--overwrite", *base])
    assert [r["env"] for r in alone["rows"]] == ["hopper"]


# ------------------------------------------------------------------------------ identity fields
def _changed_copy(src, dst):
    """A checkpoint at ``dst`` with ``src``'s arrays and one more manifest entry: other contents."""
    import shutil

    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(src.with_suffix(".msgpack"), dst.with_suffix(".msgpack"))
    manifest = json.loads(src.with_suffix(".json").read_text())
    dst.with_suffix(".json").write_text(json.dumps({**manifest, "copied": True}))
    return str(dst)


def _identity_cases(tmp):
    """Per verb: ``(base config, identity function, {field: (context, other value)}, run-control fields)``.
    A field's case changes it on ``base`` with ``context`` applied (where the field means something)."""
    from types import SimpleNamespace

    from cpjax.protocol import sweep, torcs_sweep as torcs_cp
    from cpjax.studies import antagonist, eps_blocks, eps_table

    ship = lambda env, kind: zoo.resolve(None, env, kind)  # noqa: E731
    hopper_victim = _changed_copy(ship("hopper", "victim"), tmp / "hopper_victim")
    cases = {}
    cases["sweep"] = (sweep.SweepConfig(), lambda c: sweep.run_identity(c.effective()), {
        "env": ({}, "hopper"), "victim": ({}, "examples.byo_victim:make_victim"),
        "model": ({}, _changed_copy(ship("driving", "model"), tmp / "driving_model")), "predictor": ({}, "sim"),
        "n": ({}, 2), "m": ({}, 4), "deltas": ({}, (0.5,)), "tune_seeds": ({}, 5), "test_seeds": ({}, 5),
        "budgets": ({}, (1,)), "quick": ({}, True), "max_steps": ({}, 100), "select": ({}, "first"),
        "action_set": ({}, "grid"), "action_set_size": ({}, 5), "divergence": ({}, "track_pos"), "dam": ({}, "increase"),
        "perturbation": ({}, "force"), "cw_steps": ({}, 10), "cw_search": ({}, 2), "control_seed": ({}, 1),
        "together": ({}, True), "controls": ({}, ("random", "block")), "warmup_steps": ({}, 20),
    }, {"out", "resume", "overwrite", "progress", "devices", "frames", "max_sequences", "points"})  # points: Atari only
    ant = antagonist.BudgetsConfig(env="hopper", budgets=(1,))
    host = {"backend": "host"}
    cases["antagonists"] = (ant, lambda c: antagonist._identity(c, SimpleNamespace(
        victim_sha256=zoo.victim_digest(c.victim or None, c.env))), {
        "env": ({}, "walker2d"), "mode": ({}, "perturb"), "total_steps": ({}, 1000), "victim": ({}, hopper_victim),
        "seed": ({}, 1), "set": ({}, ("lr=1e-4",)), "init_attack_logit": ({}, -1.0), "backend": ({}, "host"),
        "attack_rate": ({}, 1.0), "freeze_attack_bias": (host, True), "attack_prior": (host, 0.5),
        "budget_obs": ({}, False), "warm_start": (host, str(ship("hopper", "victim").parent / "antagonist_n1")),
        "critic_warmup": (host, 2), "train_cw_steps": ({}, 5), "train_cw_search": ({}, 1), "test_seeds": ({}, 5),
        "gate_seeds": ({}, 3), "control_seed": ({}, 1), "eval_steps": ({}, 100), "evaluations": ({}, ("force",)),
        "eps": ({"evaluations": ("eps",)}, 0.1), "eps_steps": ({"evaluations": ("eps",)}, 5),
        "eps_step": ({"evaluations": ("eps",)}, 0.5), "cw_steps": ({}, 10), "cw_search": ({}, 2), "eval_only": ({}, True),
    }, {"budgets", "out", "checkpoints", "run_dir", "resume", "checkpoint_every", "progress", "log_every",
        "max_minutes", "evaluate", "together", "overwrite", "devices"})  # the trained antagonists' files are checked per N
    eps = eps_table.EpsTableConfig(envs=("hopper",))
    cases["eps-table"] = (eps, lambda c: eps_table.run_identity(c.effective(), eps_table.resolve_checkpoints(c.effective())), {
        "envs": ({}, ("walker2d",)), "eps": ({}, ("0.1",)), "norm": ({"eps": ("0.1",)}, "l2"),
        "victim": ({"critic_attack": False, "predictor": "native"}, (hopper_victim,)),  # no model borrowed for it
        "model": ({}, (_changed_copy(ship("hopper", "model"), tmp / "hopper_model"),)), "predictor": ({}, "native"),
        "critic": ({}, (_changed_copy(ship("hopper", "critic"), tmp / "hopper_critic"),)), "critic_attack": ({}, False),
        "tune_seeds": ({}, 5), "test_seeds": ({}, 5), "budgets": ({}, (1,)), "deltas": ({}, (0.5,)), "n": ({}, 2),
        "m": ({}, 6), "action_set": ({}, "grid"), "action_set_size": ({}, 3), "divergence": ({}, "height"),
        "target": ({}, "random"), "pgd_steps": ({}, 5), "pgd_step": ({}, 0.5), "reach_steps": ({}, 5),
        "max_steps": ({}, 500), "batch_episodes": ({}, 50), "control_seed": ({}, 1), "quick": ({}, True),
    }, {"out", "resume", "overwrite", "progress", "devices"})
    blocks = eps_blocks.EpsBlocksConfig()
    cases["eps-blocks"] = (blocks, lambda c: c.identity(zoo.victim_digest(c.victim or None, c.env)), {
        "env": ({}, "walker2d"), "victim": ({}, hopper_victim), "eps": ({}, 0.1), "ks": ({}, (1,)), "stride": ({}, 3),
        "max_steps": ({}, 500), "pgd_steps": ({}, 5), "pgd_step": ({}, 0.5),
    }, {"out", "resume", "overwrite", "progress", "episodes"})  # episodes: finished ones are kept, more are added
    torcs = torcs_cp.TorcsCPConfig()
    cases["sweep --env torcs"] = (torcs, lambda c: torcs_cp.run_identity(c.effective()), {
        "frame_skip": ({}, 5), "n": ({}, 2), "m": ({}, 4), "deltas": ({}, (0.5,)), "delta_quantiles": ({}, (0.5,)),
        "tune_seeds": ({}, 3), "test_seeds": ({}, 3), "budgets": ({}, (1,)), "max_steps": ({}, 100),
        "perturbation": ({}, "force"), "cw_steps": ({}, 10), "cw_search": ({}, 2),
        "model": ({}, _changed_copy(zoo.CHECKPOINTS / "torcs/model", tmp / "torcs_model")),
        "victim": ({}, _changed_copy(zoo.CHECKPOINTS / "torcs/victim_ddpg", tmp / "torcs_victim")),
        "attack": ({"discrete": 7}, "st"), "discrete": ({}, 7), "crash_test": ({}, False), "crash_times": ({}, 10),
        "crash_targets": ({}, 3), "crash_horizon_s": ({}, 1.0), "control_seed": ({}, 1), "quick": ({}, True),
    }, {"env", "out", "crash_seeds"})  # crash_seeds: one file per replayed seed
    return cases


VERBS_WITH_IDENTITY = ("sweep", "antagonists", "eps-table", "eps-blocks", "sweep --env torcs")


@pytest.mark.parametrize("verb", VERBS_WITH_IDENTITY)
def test_every_identity_field_changes_the_identity(tmp_path, verb):
    """Every field of a verb's configuration either changes its run's identity (each changed here, in
    a context where it means something) or is named as run control that leaves it alone; a new
    field must be put on one side."""
    base, identity, changes, run_control = _identity_cases(tmp_path)[verb]
    fields = {f.name for f in dataclasses.fields(base)}
    assert set(changes) | run_control == fields and not set(changes) & run_control
    for name, (context, value) in changes.items():
        before = dataclasses.replace(base, **context)
        assert identity(dataclasses.replace(before, **{name: value})) != identity(before), name
    for name in run_control:
        f = next(f for f in dataclasses.fields(base) if f.name == name)
        value = {bool: lambda v: not v, int: lambda v: v + 3, float: lambda v: v + 1.0, str: lambda v: v + "_x",
                 tuple: lambda v: v + v[:1]}[type(f.default)](f.default)
        if verb == "antagonists" and name == "budgets":
            value = (1, 2)
        if name == "devices":  # validated: 'all' or an int
            value = "all"
        assert identity(dataclasses.replace(base, **{name: value})) == identity(base), name
