"""A property-based fuzz of every verb's command line: whatever the arguments, ``cpjax VERB ...`` exits 0
or prints one line on stderr and exits 2 -- never a traceback -- within a time bound, before any work.

The argument lists are drawn from each verb's real flags (its frozen config dataclass, through
``cpjax.config.build_parser``) with values of the right and the wrong types, huge and negative numbers,
NaN and inf, empty strings, unknown flags and paths that do not exist or cannot be written.

Each verb runs in-process through ``cpjax.cli.main`` with its *work* replaced by a tripwire: the function
where its long work starts (the progress bar, the trainer, the episode recorder, ...) raises
:class:`WorkStarts`, which counts as "the input was accepted".  Everything before it -- parsing, the
config's ``__post_init__``, the output folder's test write, loading and checking checkpoints and
factories, the size checks -- runs for real.  A tripwire that no longer exists fails the test, so a
renamed work function cannot let the fuzz start hours of training.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib
import io
import os
import signal
import time
import warnings
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from cpjax import cli
from cpjax import config as config_helpers

BOUND_S = 60.0  # one example, parse to tripwire (the slowest verbs build a MuJoCo env: a few seconds)


class WorkStarts(BaseException):
    """Raised by a tripwire: the verb accepted its input and is about to start its work."""


def _trip(*args, **kwargs):
    raise WorkStarts


# verb -> where its work starts (module, attribute); everything called before these runs for real
TRIPWIRES: dict[str, list[tuple[str, str]]] = {
    "sweep": [("cpjax.protocol.sweep", "tqdm"), ("cpjax.protocol.torcs_sweep", "run_sweep")],
    "baselines": [("cpjax.studies.baselines", "tqdm")],
    "critical-moments": [("cpjax.studies.critical_moments", "tqdm")],
    "train-victim": [("cpjax.agents.ppo.train", "train"), ("cpjax.agents.ddpg.train", "train"),
                     ("cpjax.agents.ppo.host", "train_host")],
    "train-model": [("cpjax.studies.training", "collect_transitions"),
                    ("cpjax.studies.training", "collect_host_transitions"),
                    ("cpjax.models.ram", "collect_ram_transitions"), ("cpjax.models.ram", "collect_fork_ram_transitions")],
    "train-atari": [("cpjax.agents.ppo.atari", "train_atari")],
    "train-critic": [("cpjax.agents.q_eval", "collect_rollouts")],
    "antagonists": [("cpjax.studies.antagonist", "train_antagonists"), ("cpjax.studies.antagonist", "tqdm")],
    "train-antagonist": [("cpjax.studies.antagonist", "train_antagonists"), ("cpjax.studies.antagonist", "tqdm")],
    "compare-predictors": [("cpjax.studies.compare_predictors", "trajectory_states")],
    "compare-planners": [("cpjax.studies.planners", "compare_case")],
    "first-crossing": [("cpjax.studies.first_crossing", "best_dams")],
    "frames": [("cpjax.protocol.episode_plots", "record_episodes")],
    "cp-table": [("cpjax.protocol.sweep", "tqdm")],
    "eps-table": [("cpjax.studies.eps_table", "run_task")],
    "eps-blocks": [("cpjax.studies.eps_blocks", "tqdm")],
    "atari-fidelity": [("cpjax.studies.atari_fidelity", "play_ale")],
}
# examples per verb: the verbs that build a MuJoCo env or several envs before their work get fewer
SLOW = {"train-critic": 2, "compare-predictors": 2, "compare-planners": 2, "frames": 3, "cp-table": 3, "eps-blocks": 4}
EXAMPLES = int(os.environ.get("CPJAX_FUZZ_EXAMPLES", 14))  # a deeper fuzz: CPJAX_FUZZ_EXAMPLES=500


def test_every_verb_has_a_tripwire():
    assert set(TRIPWIRES) == set(cli.VERBS)
    for verb, wires in TRIPWIRES.items():
        for module, attr in wires:
            assert callable(getattr(importlib.import_module(module), attr)), (verb, module, attr)


# ------------------------------------------------------------------------------------------ values
# Sizes beyond the machine: the largest 32-bit int, the first past it, 10**6..10**9, 2**63, 10**40.  Every
# size is bounded before its allocation (cpjax.limits), so these are drawn in CI; CPJAX_FUZZ_HUGE=1 draws
# them as often as the small ones.
HUGE = [2**31 - 1, 2**31, 2**63, 10**40, -2**63, 10**6, 10**7, 10**8, 10**9]
HUGE_ODDS = 1 if os.environ.get("CPJAX_FUZZ_HUGE") == "1" else 3
UNWRITABLE = "/proc/cpjax-fuzz/out"  # cannot be created, even by root
BAD_INTS = ["1e3", "1.5", "nan", "inf", "", "x", "0x10"]
FLOATS = ["0", "0.5", "1", "-0.0", "-1", "1e-9", "1e308", "1e400", "-1e400", "nan", "NaN", "inf", "-inf", "+inf"]
BAD_FLOATS = ["", "abc", "1,2"]
TEXT = ["", "x", "nope", "hopper", "a\nb", "é", "-", "a=b", "lr=nan", "num_envs=0", "hidden=64,64", "=1",
        "examples.byo_victim:make_victim", "examples.byo_victim:nope", "no_such_module:f", ":"]


def _paths(tmp: Path) -> list[str]:
    blocker = tmp / "a_file"
    blocker.write_text("x")
    return [str(tmp / "out"), str(tmp / "out" / "deeper"), str(blocker / "sub"), str(blocker), UNWRITABLE,
            str(tmp / "missing" / "victim"), "/nonexistent/victim_ppo", "", "examples.byo_victim:make_victim",
            "no_such_module:f", "hopper=" + str(tmp / "nope")]


def _mostly(good: st.SearchStrategy, bad: st.SearchStrategy, odds: int = 6) -> st.SearchStrategy:
    """``good`` ``odds`` times as often as ``bad``."""
    return st.one_of(*([good] * odds), bad)


def _value(action: argparse.Action, paths: list[str]) -> st.SearchStrategy[str]:
    if action.choices is not None:
        return _mostly(st.sampled_from([str(c) for c in action.choices]), st.sampled_from(["", "nope", "0"]))
    if action.type is int:  # argparse takes these; the config must judge them
        good = _mostly(st.integers(-3, 12), st.sampled_from(HUGE), HUGE_ODDS).map(str)
        return _mostly(good, st.sampled_from(BAD_INTS))
    if action.type is float:
        good = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-2, 2)).map(repr)
        return _mostly(st.one_of(good, st.sampled_from(FLOATS)), st.sampled_from(BAD_FLOATS))
    if any(w in action.dest for w in ("out", "victim", "model", "critic", "dir", "path")):
        return st.one_of(st.sampled_from(paths), st.sampled_from(TEXT))
    return st.one_of(st.sampled_from(TEXT), st.text(max_size=6))


def _option(action: argparse.Action, paths: list[str]) -> st.SearchStrategy[list[str]]:
    flag = action.option_strings[0]
    if isinstance(action, argparse.BooleanOptionalAction):
        return st.sampled_from([[flag], ["--no-" + flag[2:]]])
    v = _value(action, paths)
    if action.nargs == "+":
        return _mostly(st.lists(v, min_size=1, max_size=3).map(lambda vs: [flag, *vs]), st.just([flag]), 10)
    return _mostly(v.map(lambda x: [flag, x]), st.just([flag]), 10)  # now and then a missing value


def argument_lists(parser: argparse.ArgumentParser, paths: list[str]) -> st.SearchStrategy[list[str]]:
    real = [a for a in parser._actions if a.option_strings and a.dest != "help"
            and a.help != argparse.SUPPRESS]  # not the hidden old spellings
    junk = st.sampled_from([["--nope"], ["--nope", "1"], ["stray"], ["--"], ["-x"], ["--help"]])
    # mostly real flags; junk (unknown flags, stray words, --help) in one draw of sixteen
    options = {a.dest: _option(a, paths) for a in real}
    flag = st.sampled_from(sorted(options)).flatmap(options.__getitem__)  # every flag as often
    return st.lists(_mostly(flag, junk, 15), max_size=5).map(
        lambda ps: [x for p in ps for x in p])


# ------------------------------------------------------------------------------------------ running
@dataclasses.dataclass
class Outcome:
    kind: str  # "work" (the tripwire), "exit", "raised"
    code: int | None
    err: str
    seconds: float


class TooSlow(BaseException):
    """No outcome within the time bound (a BaseException: the verb's own error handling cannot catch it)."""


def _alarm(signum, frame):
    raise TooSlow(f"no outcome within {BOUND_S} s")


def run_verb(argv: list[str]) -> Outcome:
    """``cpjax.cli.main(argv)`` with stdout/stderr captured and warnings kept apart from stderr."""
    err = io.StringIO()
    t0 = time.perf_counter()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, BOUND_S)
    try:
        with warnings.catch_warnings(record=True), contextlib.redirect_stderr(err), \
                contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("always")
            try:
                cli.main(argv)
                return Outcome("exit", 0, err.getvalue(), time.perf_counter() - t0)
            except WorkStarts:
                return Outcome("work", None, err.getvalue(), time.perf_counter() - t0)
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
                return Outcome("exit", code, err.getvalue(), time.perf_counter() - t0)
            except BaseException as e:  # noqa: BLE001 -- the command would show this as a traceback
                import traceback

                return Outcome("raised", None, "".join(traceback.format_exception(e)), time.perf_counter() - t0)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def check(argv: list[str], o: Outcome) -> None:
    assert o.kind != "raised", f"cpjax {' '.join(map(repr, argv))} -> traceback:\n{o.err}"
    assert o.seconds < BOUND_S, f"cpjax {argv}: {o.seconds:.0f} s"
    if o.kind == "exit":
        assert o.code in (0, 2), f"cpjax {argv}: exit code {o.code}\n{o.err}"
        if o.code == 2:
            lines = o.err.strip().splitlines()
            assert len(lines) == 1 and "Traceback" not in o.err, f"cpjax {argv}: stderr is not one line:\n{o.err}"


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """The fuzz's working directory (every default output folder lands there) and the tripwires."""
    tmp = tmp_path_factory.mktemp("fuzz")
    mp = pytest.MonkeyPatch()
    mp.chdir(tmp)
    mp.delenv("CPJAX_DEBUG", raising=False)
    for wires in TRIPWIRES.values():
        for module, attr in wires:
            mp.setattr(importlib.import_module(module), attr, _trip)
    yield tmp
    mp.undo()


def _targets():
    """(verb, fixed leading args, the config class whose flags are drawn) for every verb."""
    from cpjax.protocol.torcs_sweep import TorcsCPConfig

    out = []
    for verb, (module, function, _) in cli.VERBS.items():
        out.append((verb, [], _config_of(module, function)))
    out.append(("sweep", ["--env", "torcs"], TorcsCPConfig))  # sweep --env torcs: the real TORCS' own flags
    return out


def _config_of(module: str, function: str) -> type:
    import ast
    import inspect

    mod = importlib.import_module(module)
    src = inspect.getsource(getattr(mod, function))
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) in ("parse", "parse_either"):
            return getattr(mod, node.args[0].id)  # parse_either: the first config (sweep's; TORCS' is drawn below)
    raise AssertionError(f"{module}.{function} does not call parse(Config, argv)")


TARGETS = _targets()


@pytest.mark.parametrize("verb, lead, config", TARGETS, ids=[" ".join([t[0], *t[1]]) for t in TARGETS])
def test_any_command_line_exits_0_or_one_line_and_2(workdir, verb, lead, config):
    parser = config_helpers.build_parser(config)
    paths = _paths(workdir)
    n = max(SLOW[verb], EXAMPLES // 6) if verb in SLOW else EXAMPLES

    @settings(max_examples=n, derandomize=True, deadline=None, database=None,
              suppress_health_check=list(HealthCheck), print_blob=False)
    @given(argument_lists(parser, paths))
    def prop(args):
        argv = [verb, *lead, *args]
        o = run_verb(argv)
        if os.environ.get("CPJAX_FUZZ_LOG"):  # what the examples reached: the tripwire, exit 0 or the error line
            with open(os.environ["CPJAX_FUZZ_LOG"], "a") as f:
                f.write(f"{o.kind} {o.code} {o.seconds:.2f} {argv!r} {o.err.strip()[-300:]!r}\n")
        check(argv, o)

    prop()


@pytest.mark.parametrize("argv", [
    ["sweep", "--horizon-n", "x"], ["sweep", "--nope"], ["sweep", "--deltas"], ["sweep", "--horizon-n", "4", "--horizon-m", "3"],
    ["train-victim", "--env", "nope"], ["sweep", "--out", UNWRITABLE],
])
def test_the_tripwire_harness_sees_exit_2(workdir, argv):
    # the harness itself: these fail before work with one line and exit 2
    o = run_verb(argv)
    check(argv, o)
    assert o.kind == "exit" and o.code == 2, o


def test_accepted_input_reaches_the_tripwire(workdir):
    o = run_verb(["sweep", "--out", str(workdir / "ok")])
    assert o.kind == "work", o


@pytest.mark.parametrize("args", [["sweep", "--horizon-n", "x"], ["train-critic", "--num-envs", "0"],
                                  ["compare-predictors", "--horizon-n", "5", "--horizon-m", "2"]])
def test_the_real_command_prints_one_line(args, tmp_path):
    # through a real process: import-time warnings and native libraries' logs must not add lines
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "CPJAX_DEBUG"}
    p = subprocess.run([sys.executable, "-m", "cpjax", *args], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr, p.stderr
