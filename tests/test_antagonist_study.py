"""cpjax.studies.antagonist end to end on a toy env, the layering of the antagonist code, and victims
loaded without a trainer."""

from __future__ import annotations

import ast
import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from cpjax import zoo
from cpjax.agents.ppo.networks import Actor
from cpjax.agents.ppo.train import PPOConfig
from cpjax.attacks import antagonist as ant_lib
from cpjax.envs.toy import PointMass
from cpjax.studies.antagonist import BudgetsConfig, TrainAntagonistConfig, run_budgets
from cpjax.protocol.sweep import RunMismatch

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    """Every module a file imports (absolute names), plus ``sys.path`` / ``load_experiment`` where used."""
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Attribute) and node.attr == "path" and getattr(node.value, "id", "") == "sys":
            out.add("sys.path")
        elif isinstance(node, ast.Name) and node.id == "load_experiment":
            out.add("load_experiment")
    return out


def test_antagonist_code_has_no_script_imports_and_no_layer_leak():
    package = sorted((ROOT / "cpjax/attacks/antagonist").glob("*.py"))
    assert {p.name for p in package} >= {"__init__.py", "env.py", "scheduler.py", "train.py", "evaluate.py"}
    assert not (ROOT / "cpjax/attacks/antagonist.py").exists()
    for p in package:  # attacks/ sits below studies/ and the zoo
        bad = {m for m in _imports(p) if m.startswith(("cpjax.zoo", "cpjax.studies", "experiments"))}
        assert not bad, f"{p.relative_to(ROOT)} imports {bad}"
        assert len(p.read_text().splitlines()) < 400, f"{p.name}: one job per module"
    users = [ROOT / "cpjax/studies/antagonist.py", ROOT / "benchmarks/antagonist_throughput.py",
             ROOT / "experiments/train_antagonist.py", ROOT / "experiments/antagonist_budgets.py",
             ROOT / "tests/test_antagonist.py", ROOT / "tests/test_antagonist_study.py"]
    for p in users:
        mods = _imports(p)
        assert not {m for m in mods if m.split(".")[0] in ("train_antagonist", "antagonist_budgets", "experiments")}, p
        assert not {"importlib", "importlib.util", "sys.path", "load_experiment"} & mods, p
    for name in ("train_antagonist", "antagonist_budgets"):  # thin wrappers: parse, call the study, print
        p = ROOT / "experiments" / f"{name}.py"
        tree = ast.parse(p.read_text())
        assert not [n for n in tree.body if isinstance(n, ast.ClassDef)], p
        assert [n.name for n in tree.body if isinstance(n, ast.FunctionDef)] in ([], ["main"]), p
        assert "main_guard(main)" in p.read_text() and len(p.read_text().splitlines()) < 60, p


def test_load_victim_builds_no_trainer(monkeypatch):
    """The parameter template comes from the network's init under jax.eval_shape; the policy equals
    the trainer's export (so jitted functions are shared)."""
    import cpjax.agents.ddpg.train as ddpg
    import cpjax.agents.ppo.train as ppo
    from cpjax.agents.networks import NetworkPolicy
    from cpjax.checkpoint import load_manifest
    from cpjax.envs import make

    env = make("driving")
    path = zoo.resolve(None, "driving", "victim")
    man = load_manifest(path)
    trainer = ddpg.make_train(zoo._from_dict(ddpg.DDPGConfig, man["config"]), env)
    exported = NetworkPolicy(trainer.networks.actor, env.action_space)  # what ddpg.export_policy returns

    def no_trainer(*a, **k):
        raise AssertionError("load_victim built a trainer")

    monkeypatch.setattr(ddpg, "make_train", no_trainer)
    monkeypatch.setattr(ppo, "make_train", no_trainer)
    policy, params, _ = zoo.load_victim(path, env)
    assert policy == exported and hash(policy) == hash(exported)
    assert all(isinstance(x, np.ndarray) for x in jax.tree_util.tree_leaves(params))
    assert np.all(np.isfinite(np.asarray(policy.act(params, np.zeros(env.obs_dim, np.float32)))))


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    """A random PPO-format victim and two random antagonists (N = 1, 2) on the toy point mass, saved."""
    tmp = tmp_path_factory.mktemp("antagonist_study")
    env = PointMass()
    cfg = PPOConfig(actor_hidden=(8,), critic_hidden=(8,))
    policy = zoo._victim_policy("ppo", dataclasses.asdict(cfg), env)
    zoo.save_victim(tmp / "victim", "ppo", cfg, env, policy.init(jax.random.key(0), env.obs_dim))
    aenv = ant_lib.AttackEnv(env, policy)
    for n in (1, 2):
        ant = ant_lib.Antagonist(Actor((8,), aenv.head(init_attack_logit=0.5)), env.action_space, env.obs_dim)
        ant_lib.save_antagonist(tmp / "ckpt" / f"antagonist_n{n}", ant, ant.init(jax.random.key(n), n), env=env.name)
    cfg = BudgetsConfig(env="point_mass", victim=str(tmp / "victim"), budgets=(1, 2), eval_only=True,
                        checkpoints=str(tmp / "ckpt"), out=str(tmp / "out"), test_seeds=4, eval_steps=20, cw_steps=2,
                        cw_search=1, progress=False)
    return tmp, cfg, run_budgets(cfg, "pytest")


def test_budgets_study_writes_the_table_and_refuses_to_mix(toy_run):
    tmp, cfg, result = toy_run
    out = tmp / "out" / "point_mass"
    assert {p.name for p in out.iterdir()} >= {"results.json", "results.csv", "results.md", "attacked_return_vs_n.png"}
    assert (out / "results.md").read_text().count("\n| ") == 4 + 1  # the header and one row per (N, evaluation)
    saved = json.loads((out / "results.json").read_text())
    assert saved["seeds"] == {"tune": [], "test": [0, 1, 2, 3]} and saved["command"] == "pytest"
    assert [(r["budget"], r["evaluation"]) for r in saved["table"]] == [(1, "force"), (1, "cw"), (2, "force"), (2, "cw")]
    for r in saved["table"]:
        assert r["control_attacked_matches"] == 4 and r["control_attacked_mean"] == r["attacked_mean"]
        assert 0.0 <= r["p_crash"] <= 1.0 and 0.0 <= r["p_return"] <= 1.0
        assert {"damage_per_attack", "control_damage_per_attack", "return_ci95", "crashed"} <= set(r)
    for n in ("1", "2"):
        assert len(saved["per_budget"][n]["antagonist_sha256"]) == 16
    # another configuration in the same folder is refused, not mixed
    with pytest.raises(RunMismatch, match="test_seeds"):
        run_budgets(dataclasses.replace(cfg, test_seeds=3))
    # a resumed identical run measures nothing again, and keeps the first run's record byte for byte
    before = (out / "results.json").read_bytes()
    again = run_budgets(dataclasses.replace(cfg, resume=True))
    assert again["table"] == saved["table"] and (out / "results.json").read_bytes() == before


def test_eps_evaluation_is_bounded_and_keyed_only_when_asked(toy_run, tmp_path):
    """PGD toward a' inside the ε-box: an ε too small to move the policy leaves every episode as the
    unattacked one; ε is part of the identity only when the eps evaluation runs."""
    tmp, cfg, _ = toy_run
    assert "eps" not in cfg.numbers() and "eps_steps" not in cfg.numbers()
    tiny = dataclasses.replace(cfg, budgets=(1,), evaluations=("eps",), eps=1e-7, eps_steps=3,
                               out=str(tmp_path / "out"))
    assert tiny.numbers()["eps"] == pytest.approx(1e-7)
    res = run_budgets(tiny, "pytest")
    (row,) = res["table"]
    assert row["evaluation"] == "eps" and row["attacked_mean"] > 0  # the antagonist did attack ...
    ref = {r["seed"]: r["return"] for r in res["reference"]}
    test = res["per_budget"]["1"]["evaluations"]["eps"]["test"]
    for r in test:  # ... and nothing changed
        assert r["return"] == pytest.approx(ref[r["seed"]], rel=1e-5, abs=1e-5)
    with pytest.raises(ValueError, match="needs --eps"):
        dataclasses.replace(cfg, evaluations=("eps",))  # no literature ε for the toy task
    with pytest.raises(ValueError, match="--eps must be"):
        dataclasses.replace(cfg, evaluations=("eps",), eps=-1.0)


def test_antagonist_of_another_victim_and_bad_input_are_refused(toy_run, tmp_path):
    tmp, cfg, _ = toy_run
    man = json.loads((tmp / "ckpt" / "antagonist_n1.json").read_text())
    man["victim_sha256"] = "0" * 16
    (tmp_path / "ckpt").mkdir()
    (tmp_path / "ckpt" / "antagonist_n1.json").write_text(json.dumps(man))
    (tmp_path / "ckpt" / "antagonist_n1.msgpack").write_bytes((tmp / "ckpt" / "antagonist_n1.msgpack").read_bytes())
    with pytest.raises(ValueError, match="another victim"):
        run_budgets(dataclasses.replace(cfg, budgets=(1,), checkpoints=str(tmp_path / "ckpt"), out=str(tmp_path / "out")))
    for bad in (dict(budgets=(0,)), dict(env="nowhere"), dict(evaluations=("fgsm",)), dict(test_seeds=0)):
        with pytest.raises(ValueError):
            dataclasses.replace(cfg, **bad)
    with pytest.raises(ValueError, match="budget"):
        TrainAntagonistConfig(budget=0)
    assert TrainAntagonistConfig(budget=3).budgets_config().checkpoint_path(3) == Path(
        "runs/antagonist/driving/checkpoints/antagonist_n3")


def test_cli_errors_are_one_line_exit_2(capsys):
    from cpjax.config import main_guard
    from cpjax.studies import antagonist as study

    def main(argv):
        from cpjax.config import parse

        return study.run_budgets(parse(BudgetsConfig, argv))

    with pytest.raises(SystemExit) as e:
        main_guard(main, ["--env", "point_mass"])  # a toy env has no shipped victim
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "victim" in err[0]


def test_jax_backend_trains_with_the_eps_actor_in_the_loop(toy_run, tmp_path):
    """``--mode eps`` on the JAX backend: the AttackEnv runs PGD toward a' inside ε (perturb mode);
    ε enters the identity and the manifest."""
    from cpjax.checkpoint import load_manifest

    tmp, cfg, _ = toy_run
    train = dataclasses.replace(cfg, budgets=(1,), eval_only=False, evaluate=False, mode="eps", eps=0.2,
                                eps_steps=2, total_steps=2 * 64 * 32, set=("num_envs=32", "rollout_len=64"),
                                checkpoints="", out=str(tmp_path / "out"), run_dir=str(tmp_path / "run"))
    assert train.numbers()["eps"] == pytest.approx(0.2) and "eps" not in dataclasses.replace(train, mode="force").numbers()
    from cpjax.protocol.antagonists import prepare

    prep = prepare(train)
    from cpjax.attacks.pgd import PGD

    assert prep.aenv.mode == "perturb" and isinstance(prep.aenv.perturbation, PGD)
    assert float(prep.aparams.perturb.eps) == pytest.approx(0.2)
    path = run_budgets(train)["trained"][0]
    assert load_manifest(path)["train_eps"] == {"eps": 0.2, "pgd_steps": 2, "pgd_step": 0.25}


def test_a_kept_evaluation_of_a_replaced_antagonist_is_measured_again_or_refused(toy_run, tmp_path, capsys):
    """A resume re-checks each kept evaluation against its antagonist's file: ``--eval-only`` measures
    a replaced one again; a replaced one this run does not measure is refused, never kept."""
    import shutil

    from cpjax.protocol.runs import file_digest

    tmp, cfg, _ = toy_run
    shutil.copytree(tmp / "ckpt", tmp_path / "ckpt")
    mine = dataclasses.replace(cfg, evaluations=("force",), checkpoints=str(tmp_path / "ckpt"), out=str(tmp_path / "out"))
    first = run_budgets(mine)
    env = PointMass()
    ant, _, _ = ant_lib.load_antagonist(tmp_path / "ckpt" / "antagonist_n1", env)
    for n in (1, 2):  # the same paths, other antagonists
        ant_lib.save_antagonist(tmp_path / "ckpt" / f"antagonist_n{n}", ant, ant.init(jax.random.key(10 + n), n), env=env.name)
    with pytest.raises(RunMismatch, match="antagonist N=2 changed"):  # kept, not measured by this run
        run_budgets(dataclasses.replace(mine, budgets=(1,), resume=True))
    again = run_budgets(dataclasses.replace(mine, resume=True))
    assert "N=1 is measured again" in capsys.readouterr().out
    for n in ("1", "2"):
        entry = again["per_budget"][n]
        assert entry["antagonist_sha256"] == file_digest(tmp_path / "ckpt" / f"antagonist_n{n}")
        assert entry["antagonist_sha256"] != first["per_budget"][n]["antagonist_sha256"]
    # the control seed moves the control's times, nothing else
    other = run_budgets(dataclasses.replace(mine, control_seed=1, out=str(tmp_path / "seed1")))
    a, b = (r["per_budget"]["1"]["evaluations"]["force"] for r in (again, other))
    assert a["test"] == b["test"] and [r["attacked"] for r in a["control"]] == [r["attacked"] for r in b["control"]]
    assert [r["first_attack"] for r in a["control"]] != [r["first_attack"] for r in b["control"]]


def test_training_never_replaces_an_antagonist_without_overwrite(toy_run, tmp_path, capsys):
    """train-antagonist ``--out`` and antagonists ``--checkpoints`` at an existing checkpoint (as a
    shipped one): one line before any training, the file untouched."""
    from fakes import cli_fails

    tmp, cfg, _ = toy_run
    target = tmp / "ckpt" / "antagonist_n1"
    before = target.with_suffix(".msgpack").read_bytes()
    tiny = ["--env", "point_mass", "--victim", cfg.victim, "--total-steps", "64", "--no-progress",
            "--run-dir", str(tmp_path / "run"), "--set", "num_envs=2", "rollout_len=32"]
    cli_fails(capsys, ["train-antagonist", "--budgets", "1", "--out", str(target), "--results", str(tmp_path / "r"), *tiny],
              "pass --overwrite to replace it, or another --out")
    cli_fails(capsys, ["antagonists", "--budgets", "1", "--checkpoints", str(target.parent), "--out", str(tmp_path / "r"),
                       "--no-evaluate", *tiny], "pass --overwrite to replace it, or another --checkpoints")
    assert target.with_suffix(".msgpack").read_bytes() == before
