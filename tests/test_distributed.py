"""One study over two processes on localhost (``cpjax.distributed``: jax.distributed, gloo on the CPU).

The sweep runs on ``tests.fakes``' seeded cliff, whose every seed has its own start and its own
critical step: a process that ran the wrong seeds, or results gathered in the wrong order, change
the returns and the crashes.  Two processes of one device each must give what one process of two
devices gives (the same per-device batches, so bit for bit), resume after a peer was killed, and
end a run whose peer hangs or never joins with one line within the bounded wait.
"""

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import jax
import pytest

from cpjax.distributed import DistributedConfig, split_argv
from cpjax.protocol.sweep import SweepConfig, run_sweep
from tests.fakes import cli_fails

ROOT = Path(__file__).resolve().parents[1]
WORLD = dict(env="tests.fakes:make_seeded_cliff", victim="tests.fakes:make_zero_victim", predictor="sim",
             perturbation="force", deltas=(0.5, 3.0), tune_seeds=3, test_seeds=3, budgets=(1,))
# as many tuning as test seeds: one batch shape (4, padded over 2 devices), one compile per episode function
PEER_TIMEOUT = 5  # seconds: the bounded wait the fault tests allow for (plus start-up and the supervisor's grace)
GRACE = 5  # cpjax.distributed.GRACE_S

two = pytest.mark.skipif(jax.device_count() < 2, reason="the one-process baseline needs 2 devices "
                                                        "(XLA_FLAGS=--xla_force_host_platform_device_count=2)")


def _flags(out: Path) -> list[str]:
    flags = []
    for k, v in WORLD.items():
        flags += [f"--{k.replace('_', '-')}", *(map(str, v) if isinstance(v, tuple) else [str(v)])]
    return [*flags, "--no-progress", "--out", str(out)]


@pytest.fixture
def launcher(monkeypatch, capfd):
    """``cpjax ARGV`` run by this process (``cpjax.cli.main``: the launcher and supervisor share this
    session's imports; only the processes of the run are new), each process of the run given one CPU
    device and this session's compilation cache (a later run reads what an earlier one compiled).

    ``launcher(argv, fault=(path, process_id, signal))`` sends ``signal`` to the child that runs
    ``process_id`` once ``path`` was written anew; returns ``(exit code, stdout, stderr, seconds from
    the signal to the end)``.
    """
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    cache = jax.config.jax_compilation_cache_dir
    if cache:
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", cache)
        monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    monkeypatch.setattr(sys, "argv", ["cpjax"])
    monkeypatch.chdir(ROOT)

    def run(argv: list[str], fault: tuple[Path, int, int] | None = None) -> tuple[int, str, str, float]:
        from cpjax.cli import main

        done, sent, failed = threading.Event(), [], []
        if fault is not None:
            path, pid, sig = fault
            after = path.stat().st_mtime if path.exists() else 0.0

            def inject():
                try:
                    while not (path.exists() and path.stat().st_mtime > after):
                        if done.wait(0.05):
                            return
                    sent.append(time.time())
                    os.kill(_child(os.getpid(), pid), sig)
                except Exception as e:  # reported by the test, not lost in a thread
                    failed.append(e)

            threading.Thread(target=inject, daemon=True).start()
        capfd.readouterr()
        try:
            main(argv)
            code = 0
        except SystemExit as e:
            code = e.code
        done.set()
        out, err = capfd.readouterr()
        assert not failed, failed
        assert fault is None or sent, f"{fault[0]} was not written before the run ended: {err}"
        return code, out, err, time.time() - (sent[0] if sent else 0.0)

    return run


def _child(parent: int, process_id: int) -> int:
    """The pid of the supervisor ``parent``'s child that runs ``--process-id process_id``."""
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == parent:
                args = (d / "cmdline").read_bytes().split(b"\0")
                if args[args.index(b"--process-id") + 1] == str(process_id).encode():
                    return int(d.name)
        except (OSError, ValueError, IndexError):
            continue
    raise LookupError(f"no child of {parent} runs process {process_id}")


def _one_line_fault(code: int, err: str, waited: float, bound: float) -> str:
    """The run ended with exit code 1 and one line on stderr, no traceback, within ``bound`` s."""
    lines = err.strip().splitlines()
    assert code == 1, err
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    assert waited < bound, f"the run took {waited:.0f} s to stop (bound {bound} s): {err}"
    return lines[0]


@pytest.mark.slow
@two
def test_two_processes_equal_one_survive_faults_and_resume(tmp_path, launcher):
    """Three runs of one command, one fault each: a peer killed at its first save, a peer hung at the
    resumed run's first save, then the run that finishes."""
    one = run_sweep(SweepConfig(**WORLD, out=str(tmp_path / "one"), devices="all", progress=False))
    assert one["table"][0]["attack"]["crashed"] > 0  # the comparison below is of real attacks
    out = tmp_path / "two"
    argv = ["sweep", *_flags(out), "--processes", "2", "--peer-timeout", str(PEER_TIMEOUT)]
    results = out / WORLD["env"] / "results.json"

    # a peer killed mid-run: the survivor's collective fails at once
    code, _, err, waited = launcher(argv, fault=(results, 1, signal.SIGKILL))
    line = _one_line_fault(code, err, waited, GRACE + 30)
    assert "process 1 of 2 was killed by SIGKILL" in line and "re-run the same command to resume" in line, line
    saved = json.loads(results.read_text())  # whole: every write was an atomic rename
    assert saved["complete"] is False and saved["reference"] == one["reference"]

    # a peer that hangs (stopped) in the resumed run: its heartbeats stop, every process ends within
    # the peer timeout
    code, _, err, waited = launcher(argv, fault=(results, 1, signal.SIGSTOP))
    line = _one_line_fault(code, err, waited, PEER_TIMEOUT + GRACE + 30)
    assert "process 1 of 2 sent no heartbeat" in line and "--peer-timeout" in line, line
    assert json.loads(results.read_text())["complete"] is False

    # the same command resumes and finishes: what one process of two devices found, bit for bit
    code, stdout, err, _ = launcher(argv)
    assert code == 0, err
    res = json.loads(results.read_text())
    assert res["complete"] and res["config"]["devices"] == "all"  # the global mesh, not a copy of the work
    assert res["processes"] == 2 and one["processes"] == 1  # recorded, and not part of the identity
    for key in ("identity", "seeds", "reference", "budgets", "table"):
        assert res[key] == one[key], key
    assert sorted(p.name for p in results.parent.iterdir()) == sorted(
        p.name for p in (tmp_path / "one" / WORLD["env"]).iterdir())  # nothing half-written or left over
    assert "budget 1:" in stdout and "[Gloo]" not in stdout + err


def test_a_peer_that_never_joins_ends_with_one_line(tmp_path, launcher):
    from cpjax.distributed import free_port

    t0 = time.time()
    code, _, err, _ = launcher(["sweep", *_flags(tmp_path), "--coordinator", f"127.0.0.1:{free_port()}",
                                "--num-processes", "2", "--process-id", "0", "--join-timeout", "2"])
    line = _one_line_fault(code, err, time.time() - t0, 2 + 60)  # the wait, and an interpreter's imports on a busy CI machine
    assert "process 0 of 2" in line and "joined the coordinator" in line and "--join-timeout" in line, line
    assert not (tmp_path / WORLD["env"] / "results.json").exists()


def test_bad_distributed_input_is_one_line_before_any_process_starts(capsys, tmp_path):
    cli_fails(capsys, ["sweep", "--processes", "-1"], "--processes must be >= 1")
    cli_fails(capsys, ["sweep", "--processes", "two"], "--processes expects an integer, got 'two'")
    cli_fails(capsys, ["sweep", "--processes", "2", "--coordinator", "h:1"], "exclude each other")
    cli_fails(capsys, ["sweep", "--coordinator", "nohost"], "HOST:PORT")
    cli_fails(capsys, ["sweep", "--coordinator", "h:70000", "--num-processes", "2", "--process-id", "0"], "1..65535")
    cli_fails(capsys, ["sweep", "--coordinator", "h:1", "--num-processes", "2", "--process-id", "2"],
              "--process-id must be in 0..1")
    cli_fails(capsys, ["sweep", "--processes", "2", "--peer-timeout", "nan"], "--peer-timeout must be")
    cli_fails(capsys, ["sweep", "--processes", "2", "--num-processes", "2"], "go with --coordinator")
    # the verb's own flags are checked by the launcher, once, before it starts any process
    cli_fails(capsys, ["sweep", "--processes", "2", "--tune-seeds", "0", "--out", str(tmp_path)], "tune_seeds")
    cli_fails(capsys, ["eps-table", "--processes", "2", "--devices", "two", "--out", str(tmp_path)],
              "--devices must be 'all' or an int")
    # antagonists splits its evaluation, not its training
    cli_fails(capsys, ["antagonists", "--processes", "2", "--out", str(tmp_path)], "pass --eval-only")
    assert not any(tmp_path.iterdir())


def test_distributed_flags_are_split_from_the_verbs():
    cfg, rest = split_argv(["--env", "hopper", "--processes=2", "--peer-timeout", "7", "--progress", "--out", "x"])
    assert cfg == DistributedConfig(processes=2, peer_timeout=7.0)
    assert rest == ["--env", "hopper", "--progress", "--out", "x"]
    assert not split_argv(["--out", "x"])[0].active
