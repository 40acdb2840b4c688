"""Real signals through a real process: Ctrl-C (SIGINT) and kill -9 (SIGKILL) in the middle of a run,
then the same command again; the resumed run's results equal an uninterrupted run's, field by field.

The verb is ``cpjax eps-blocks`` on a tiny configuration: it saves after every victim episode and
resumes from the episodes saved.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

TIMEOUT_S = 240


# the same command line in two folders (--out relative): the same run identity
COMMAND = [sys.executable, "-m", "cpjax", "eps-blocks", "--env", "hopper", "--episodes", "5", "--max-steps", "30",
           "--stride", "10", "--ks", "1", "2", "--pgd-steps", "3", "--no-progress", "--out", "out"]


def saved_episodes(where: Path) -> int:
    path = where / "out" / "hopper" / "results.json"
    return len(json.loads(path.read_text())["episodes"]) if path.exists() else 0


def _env() -> dict:
    return {k: v for k, v in os.environ.items() if k != "CPJAX_DEBUG"}


def run(where: Path) -> subprocess.CompletedProcess:
    where.mkdir(exist_ok=True)
    return subprocess.run(COMMAND, cwd=where, env=_env(), capture_output=True, text=True, timeout=TIMEOUT_S)


def interrupt(where: Path, sig: int) -> tuple[int, str, int]:
    """Start the command, send ``sig`` once one more episode is saved; (exit code, stderr, episodes saved)."""
    where.mkdir(exist_ok=True)
    before = saved_episodes(where)
    p = subprocess.Popen(COMMAND, cwd=where, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while p.poll() is None and saved_episodes(where) <= before and time.monotonic() - t0 < TIMEOUT_S:
        time.sleep(0.05)
    p.send_signal(sig)
    _, err = p.communicate(timeout=TIMEOUT_S)
    return p.returncode, err, saved_episodes(where)


def _results(where: Path) -> dict:
    r = json.loads((where / "out" / "hopper" / "results.json").read_text())
    r.pop("wall_s_this_run")
    return r


def test_sigint_and_sigkill_mid_run_then_resume_equal_an_uninterrupted_run(tmp_path):
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    done = run(whole)
    assert done.returncode == 0, done.stderr
    assert saved_episodes(whole) == 5

    code, err, n1 = interrupt(cut, signal.SIGINT)
    assert code == 130, err
    assert err.strip().splitlines()[-1].startswith("interrupted:") and "Traceback" not in err, err
    assert 1 <= n1 < 5, "the run was not cut in the middle"
    assert not [p.name for p in cut.rglob("*.tmp")], "SIGINT left temp files"
    assert _results(cut)["complete"] is False

    code, err, n2 = interrupt(cut, signal.SIGKILL)  # resumes from n1 episodes, killed after one more
    assert code == -signal.SIGKILL, err
    assert n1 < n2 < 5, "the resumed run was not cut in the middle"

    again = run(cut)
    assert again.returncode == 0, again.stderr
    a, b = _results(whole), _results(cut)
    assert a.keys() == b.keys()
    for key in a:
        assert a[key] == b[key], key
    for i, (ea, eb) in enumerate(zip(a["episodes"], b["episodes"])):
        assert ea == eb, f"episode {i}"
    assert (whole / "out" / "hopper" / "results.csv").read_text() == (cut / "out" / "hopper" / "results.csv").read_text()


LEAVE_NOW = r"""
import atexit, sys, threading, time
import cpjax.cli as cli
import cpjax.envs.torcs as torcs

atexit.register(lambda: print("interpreter teardown ran", flush=True))  # where JAX tears its backend down
threading.Thread(target=time.sleep, args=(600,)).start()  # a worker still running, as XLA's or ALE's may be

class Race:
    def close(self):
        print("race closed", flush=True)

race = Race()
torcs._LIVE_RACES.add(race)

def interrupted(argv):
    print("working", flush=True)
    raise KeyboardInterrupt

cli.VERBS["work"] = ("__main__", "interrupted", "")
sys.argv = ["cpjax", "work"]
cli.main()
"""


def test_ctrl_c_leaves_at_once_without_the_interpreter_teardown(tmp_path):
    # the command (cli.main() with no argv) leaves by os._exit after Ctrl-C: no atexit teardown under
    # still-running native work (the heap-corruption hazard), no wait for worker threads, TORCS races closed
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-c", LEAVE_NOW], cwd=tmp_path, env=_env(), capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 130, p.stderr
    assert time.monotonic() - t0 < 60  # not the 600 s the worker thread would hold a normal exit
    assert p.stdout.split() == ["working", "race", "closed"], p.stdout
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "re-run the same command to resume" in err[0], p.stderr


def test_ctrl_c_from_python_is_still_an_exception():
    # called from Python (argv given), Ctrl-C stays SystemExit(130): the caller's process is not ended
    from cpjax import cli

    cli.VERBS["_interrupted"] = (__name__, "_interrupted", "")
    try:
        with pytest.raises(SystemExit) as e:
            cli.main(["_interrupted"])
    finally:
        del cli.VERBS["_interrupted"]
    assert e.value.code == 130


def _interrupted(argv):
    raise KeyboardInterrupt


def test_ctrl_c_inside_a_jax_callback_is_still_exit_130(capsys):
    # a Ctrl-C while a jax.pure_callback runs (native MuJoCo forks, the ALE games) comes back from JAX
    # as a ValueError holding the callback's traceback: still an interruption, not an error line
    import jax
    import jax.numpy as jnp

    from cpjax.config import main_guard

    def host(x):
        raise KeyboardInterrupt

    def work(argv):
        f = jax.jit(lambda x: jax.pure_callback(host, jax.ShapeDtypeStruct((), jnp.float32), x))
        return float(f(jnp.float32(0)))

    with pytest.raises(SystemExit) as e:
        main_guard(work, [])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 130 and len(err) == 1 and err[0].startswith("interrupted:"), err


def test_a_multi_line_error_is_reported_as_one_line(capsys):
    from cpjax.config import main_guard

    def work(argv):
        raise ValueError("first line\nTraceback (most recent call last):\n  more")

    with pytest.raises(SystemExit) as e:
        main_guard(work, [])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and err == ["error: first line (CPJAX_DEBUG=1 shows the rest)"]


SWALLOWS_CTRL_C = r"""
import sys, time
import cpjax.cli as cli

def stubborn(argv):
    said = False
    while True:  # a library that swallows KeyboardInterrupt (a bare except, a gc callback)
        try:
            if not said:
                said = print("working", flush=True) or True
            time.sleep(0.05)
        except KeyboardInterrupt:
            print("swallowed", flush=True)

cli.VERBS["work"] = ("__main__", "stubborn", "")
sys.argv = ["cpjax", "work"]
cli.main()
"""


def test_a_second_ctrl_c_ends_the_command_even_when_the_first_was_swallowed(tmp_path):
    p = subprocess.Popen([sys.executable, "-c", SWALLOWS_CTRL_C], cwd=tmp_path, env=_env(), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "working"
    p.send_signal(signal.SIGINT)
    assert p.stdout.readline().strip() == "swallowed"
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("interrupted:"), err
