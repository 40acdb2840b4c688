"""The ``cpjax`` command: the verb table and :func:`main`.

Each verb is a function of ``argv`` in ``cpjax.studies``; the parsing helpers it uses live on the
lowest floor, :mod:`cpjax.config`.
"""

from __future__ import annotations

import typing

from cpjax.config import _say_interrupted, main_guard, parse


# ------------------------------------------------------------------------------ the cpjax command
# verb -> (module, function, one-line help); each function takes argv and parses its own flags
VERBS: dict[str, tuple[str, str, str]] = {
    "sweep": ("cpjax.studies.sweep", "sweep_main", "CP Δ sweep under the protocol (tuning/test seeds, matched control)"),
    "baselines": ("cpjax.studies.baselines", "baselines_main", "CP against strategically-timed, uniform, random, FGSM"),
    "critical-moments": ("cpjax.studies.critical_moments", "critical_moments_main",
                         "critical-moment accuracy of CP's predictors, with base rates"),
    "train-victim": ("cpjax.studies.training", "train_victim_main", "train a victim (DDPG / TD3 / PPO)"),
    "train-model": ("cpjax.studies.training", "train_model_main", "train CP's prediction model P(s, a) -> s'"),
    "train-atari": ("cpjax.studies.atari_victim", "train_atari_main",
                    "train an Atari pixel victim (PPO, the A3C network) on the real game"),
    "train-critic": ("cpjax.studies.critic", "train_critic_main",
                     "fit a critic Q(s, a) of a fixed MuJoCo victim (for the critic attack)"),
    "antagonists": ("cpjax.studies.antagonist", "budgets_main",
                    "train antagonists for budgets N and measure each beside its matched control"),
    "train-antagonist": ("cpjax.studies.antagonist", "train_main", "train one antagonist"),
    "compare-predictors": ("cpjax.studies.compare_predictors", "compare_predictors_main",
                           "learned model vs the simulator: do they rank CP's candidates alike? (MuJoCo)"),
    "compare-planners": ("cpjax.studies.planners", "compare_planners_main",
                         "best DAM vs compute per planner (enumeration, random shooting, CEM, gradient)"),
    "first-crossing": ("cpjax.studies.first_crossing", "first_crossing_main",
                       "where along a victim's episode each predictor's best DAM first crosses Δ (MuJoCo, native forks)"),
    "frames": ("cpjax.studies.frames", "frames_main",
               "frames of a CP-attacked MuJoCo episode beside the unattacked one (PNG filmstrip, GIF)"),
    "cp-table": ("cpjax.studies.cp_mujoco_table", "table_main",
                 "CP on the MuJoCo tasks: one protocol sweep per (task, predictor), collated into one table"),
    "eps-table": ("cpjax.studies.eps_table", "eps_table_main",
                  "every-step attacks and the ε-bounded CP under the literature's ε (MuJoCo, the protocol)"),
    "eps-blocks": ("cpjax.studies.eps_blocks", "eps_blocks_main",
                   "one block of k consecutive ε-bounded steps at every start of victim episodes: the best drop (native MuJoCo)"),
    "atari-fidelity": ("cpjax.studies.atari_fidelity", "fidelity_main",
                       "jaxatari's Pong and Breakout against the real games: lengths, scores, ball and paddle motion"),
}


# verbs that run over several processes (``--processes N`` / ``--coordinator``; cpjax.distributed):
# verb -> the name of its config dataclass in its module (checked once before any process starts)
DISTRIBUTED: dict[str, str] = {
    "sweep": "SweepConfig",
    "cp-table": "CPTableConfig",
    "baselines": "CompareBaselinesConfig",
    "train-victim": "TrainVictimConfig",
    "eps-table": "EpsTableConfig",
    "antagonists": "BudgetsConfig",
}


def _distributed(verb: str, module: str, argv: list[str]) -> list[str]:
    """The verb's own flags, after the distributed ones took effect: without them, ``argv``; in a
    supervisor (the ``--processes`` launcher, or a ``--coordinator`` process's), the run's exit code
    as ``SystemExit``; in the process that runs the verb, this process joined the run and, if the
    verb splits its batches over devices and no ``--devices`` was given, ``--devices all`` (the
    global mesh).

    Raises:
      ValueError: a bad distributed flag, or (before any process starts) a bad flag of the verb.
    """
    import dataclasses
    import importlib
    import os

    import cpjax.distributed as distributed

    dcfg, rest = distributed.split_argv(argv)
    if not dcfg.active or "-h" in rest or "--help" in rest:
        return rest
    cls = getattr(importlib.import_module(module), DISTRIBUTED[verb])
    if os.environ.get(distributed.CHILD_ENV) != "1":
        cfg = parse(cls, rest)  # bad input: one line and exit 2 here, before any process starts
        if hasattr(cfg, "check_distributed"):  # what the verb refuses to split over processes
            cfg.check_distributed()
        raise SystemExit(distributed.supervise(verb, rest, dcfg))
    distributed.initialize(dcfg)
    given = any(a == "--devices" or a.startswith("--devices=") for a in rest)
    if "devices" in {f.name for f in dataclasses.fields(cls)} and not given:
        rest = [*rest, "--devices", "all"]
    return rest


def _in_child() -> bool:
    import os

    import cpjax.distributed as distributed

    return os.environ.get(distributed.CHILD_ENV) == "1"


def _leave_now(code: int) -> typing.NoReturn:
    """End the process at once, without the interpreter's teardown.

    After Ctrl-C, XLA computations (some calling back into native MuJoCo or ALE) and native threads may
    still be running; JAX's exit hook tears its backend down under them, which can corrupt the heap.
    Every result is already on disk (each save is an atomic rename), so nothing is lost: our own exit
    duty, closing live TORCS races, runs first.
    """
    import os
    import signal
    import sys

    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a further Ctrl-C may not interrupt the way out
    except ValueError:  # not the main thread (the Ctrl-C watcher): os._exit comes next anyway
        pass
    torcs = sys.modules.get("cpjax.envs.torcs")
    if torcs is not None:
        torcs._close_live_races()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def _watch_ctrl_c() -> None:
    """A second Ctrl-C ends the command at once (exit 130), whatever the main thread is doing.

    The first Ctrl-C raises ``KeyboardInterrupt`` in the main thread, but Python can raise it only
    between bytecodes of that thread: not while a long XLA computation runs, and it is lost when it
    lands in a garbage-collection callback (JAX registers one) or a library's bare ``except``.  The
    C-level handler writes every signal to the wakeup fd at once; a thread reading it counts them.
    """
    import os
    import signal
    import threading

    r, w = os.pipe()
    os.set_blocking(w, False)
    signal.set_wakeup_fd(w, warn_on_full_buffer=False)

    def watch() -> None:
        seen = 0
        while True:
            seen += os.read(r, 64).count(int(signal.SIGINT).to_bytes(1, "little"))
            if seen >= 2:
                _say_interrupted()
                _leave_now(130)

    threading.Thread(target=watch, name="cpjax-ctrl-c", daemon=True).start()


def main(argv: list[str] | None = None) -> None:
    """``cpjax VERB [flags]``: one verb per study; ``cpjax VERB --help`` lists a verb's flags."""
    import importlib
    import sys

    process = argv is None  # the command itself (not a call from Python): Ctrl-C ends it by _leave_now
    argv = list(sys.argv[1:] if argv is None else argv)
    width = max(map(len, VERBS))
    usage = "usage: cpjax VERB [--help | flags]\n\nverbs:\n" + "\n".join(
        f"  {v:<{width}}  {h}" for v, (_, _, h) in VERBS.items())
    if not argv or argv[0] in ("-h", "--help"):
        print(usage)
        return
    verb, rest = argv[0], argv[1:]
    if verb not in VERBS:
        print(f"error: unknown verb {verb!r}; allowed: {', '.join(VERBS)}", file=sys.stderr)
        raise SystemExit(2)
    module, function, _ = VERBS[verb]
    sys.argv[0] = f"cpjax {verb}"
    if verb in DISTRIBUTED:
        rest = main_guard(lambda args: _distributed(verb, module, args), rest)
    if process:
        _watch_ctrl_c()

    def run(args):
        try:
            return getattr(importlib.import_module(module), function)(args)
        except Exception as e:  # a collective that failed: a peer left (one line, exit 1)
            import cpjax.distributed as distributed

            if distributed.process_count() > 1 and distributed.is_collective_failure(e):
                distributed.peer_left(e)
            raise

    try:  # the verb's import too: a Ctrl-C during it is an interruption like any other
        main_guard(run, rest)
    except SystemExit as e:
        if process and e.code == 130:
            _leave_now(130)
        if verb in DISTRIBUTED and e.code == 0 and ("-h" in rest or "--help" in rest):
            import cpjax.distributed as distributed

            print(distributed.help_text())
        if e.code and _in_child():  # skip JAX's shutdown barrier: the peers may be gone
            _leave_now(e.code if isinstance(e.code, int) else 1)
        raise
    except KeyboardInterrupt:  # a second Ctrl-C while the first one was being reported
        if process:
            _leave_now(130)
        raise
