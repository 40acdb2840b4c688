"""No verb replaces an earlier run's results (a committed table or figure) without ``--overwrite``: it
refuses in one line naming the file, before any work, and leaves the file as it was."""

from __future__ import annotations

import pytest

from fakes import cli_fails
from cpjax.protocol import runs

# verb, its flags, the file of an earlier run it would replace (relative to --out's folder)
CASES = [
    ("baselines", ["--env", "driving"], "driving/results.json"),
    ("baselines", ["--env", "driving"], "driving/baselines.png"),
    ("critical-moments", ["--env", "driving"], "driving/results.json"),
    ("compare-predictors", ["--env", "hopper"], "hopper/results.json"),
    ("compare-planners", [], "planners.json"),
    ("first-crossing", ["--env", "hopper"], "hopper/results.json"),
    ("frames", ["--env", "hopper"], "hopper/frames.json"),
    ("atari-fidelity", [], "fidelity.json"),
]


def _argv(tmp_path, verb, flags, rel):
    return [verb, *flags, "--out", str(tmp_path / rel if verb == "compare-planners" else tmp_path)]


@pytest.mark.parametrize("verb,flags,rel", CASES, ids=[f"{v}:{r}" for v, _, r in CASES])
def test_a_verb_refuses_to_replace_results_without_overwrite(tmp_path, capsys, monkeypatch, verb, flags, rel):
    import importlib

    import jax

    from cpjax.cli import VERBS, main

    importlib.import_module(VERBS[verb][0])  # its decorators jit at import, not at work
    earlier = tmp_path / rel
    earlier.parent.mkdir(parents=True, exist_ok=True)
    earlier.write_bytes(b'{"kept": [1, 2, 3]}\n\x00')

    def no_work(*a, **k):
        raise AssertionError(f"{verb} compiled something before refusing")

    monkeypatch.setattr(jax, "jit", no_work)
    err = cli_fails(capsys, _argv(tmp_path, verb, flags, rel), str(earlier))
    assert "--overwrite" in err
    assert earlier.read_bytes() == b'{"kept": [1, 2, 3]}\n\x00'

    class Passed(Exception):
        pass

    def passed(folder):
        raise Passed

    monkeypatch.setattr(runs, "ensure_writable", passed)  # called once the check has let the run through
    with pytest.raises(Passed):
        main([*_argv(tmp_path, verb, flags, rel), "--overwrite"])


RESUMING = [("sweep", [], "driving/results.json"), ("eps-table", ["--envs", "hopper"], "results.json"),
            ("eps-blocks", [], "hopper/results.json")]


@pytest.mark.parametrize("verb,flags,rel", RESUMING, ids=[v for v, _, _ in RESUMING])
def test_no_resume_refuses_to_replace_an_earlier_run_without_overwrite(tmp_path, capsys, monkeypatch, verb, flags, rel):
    """A verb that resumes: ``--no-resume`` over an earlier run's results (a committed run's) is refused
    in one line before any work; ``--overwrite`` starts afresh without reading them."""
    import importlib

    from cpjax.cli import VERBS

    module = importlib.import_module({"sweep": "cpjax.protocol.sweep"}.get(verb, VERBS[verb][0]))  # where its work is
    earlier = tmp_path / rel
    earlier.parent.mkdir(parents=True, exist_ok=True)
    earlier.write_bytes(b"not even JSON\n")
    monkeypatch.setattr(module, "read_json", lambda *a, **k: pytest.fail("read the earlier run"))
    cli_fails(capsys, [verb, *flags, "--out", str(tmp_path), "--no-resume"], f"{earlier} exists (--no-resume")
    assert earlier.read_bytes() == b"not even JSON\n"
    if verb == "sweep":
        cfg = module.SweepConfig(out=str(tmp_path), overwrite=True)
        assert module.prepare_output(cfg) == (tmp_path / "driving", None)  # afresh: the damaged file is not read
    if verb == "eps-table":
        cfg = module.EpsTableConfig(envs=("hopper",), out=str(tmp_path), overwrite=True)
        assert module.prepare_output(cfg, {}) == (tmp_path, None)


@pytest.mark.parametrize("argv,earlier", [
    (["{tmp}/model", "1", "1", "2", "1"], "model.json"),
    (["{tmp}/model", "1", "1", "2", "1"], "model.msgpack"),
])
def test_the_torcs_model_script_refuses_to_replace_a_checkpoint(tmp_path, capsys, argv, earlier):
    """``python -m cpjax.studies.torcs_model OUT ...``: an existing model (a shipped one) needs ``--overwrite``,
    refused before TORCS is started."""
    from cpjax.config import main_guard
    from cpjax.studies import torcs_model

    (tmp_path / earlier).write_bytes(b"kept")
    argv = [a.format(tmp=tmp_path) for a in argv]
    with pytest.raises(SystemExit) as e:
        main_guard(torcs_model.main, argv)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and str(tmp_path / earlier) in err and "--overwrite" in err
    assert (tmp_path / earlier).read_bytes() == b"kept"
    with pytest.raises(SystemExit):
        main_guard(torcs_model.main, argv[:3])
    assert "usage: python -m cpjax.studies.torcs_model" in capsys.readouterr().err


def test_the_sim_to_sim_script_refuses_to_replace_its_table(tmp_path):
    from cpjax.studies import torcs_sim2sim

    (tmp_path / "sim_to_sim.json").write_text("{}\n")
    with pytest.raises(FileExistsError, match="sim_to_sim.json exists; pass --overwrite"):
        torcs_sim2sim.main(str(tmp_path / "sim_to_sim.json"))
    assert (tmp_path / "sim_to_sim.json").read_text() == "{}\n"


def test_every_benchmark_refuses_to_replace_its_table(tmp_path):
    """The benchmarks write the committed tables under results/benchmarks: never replaced unasked (each
    run as a script, all at once)."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).parents[1]
    scripts = ["antagonist_throughput", "atari_train_speed", "cp_throughput", "determinism", "ppo_inverted_pendulum",
               "scaling"]
    earlier = tmp_path / "bench.json"
    earlier.write_text('{"kept": 1}\n')
    runs = {s: subprocess.Popen([sys.executable, str(root / "benchmarks" / f"{s}.py"), "--out", str(earlier)], cwd=root,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for s in scripts}
    for s, p in runs.items():
        out, err = p.communicate(timeout=300)
        assert p.returncode == 2 and err.strip() == f"error: {earlier} exists; pass --overwrite to replace it, or another --out", (s, err)
    assert earlier.read_text() == '{"kept": 1}\n'
