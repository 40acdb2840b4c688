"""A typed command line generated from a frozen dataclass (one dataclass per experiment).

Each field becomes ``--field-name``; its type annotation gives the parser (``int``, ``float``,
``str``, ``bool`` as ``--flag/--no-flag``, ``tuple[float, ...]`` as a space-separated list,
``Literal[...]`` as choices) and ``field(metadata={"help": ...})`` its help text.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from typing import Any, Literal, TypeVar, get_args, get_origin

T = TypeVar("T")


def _parser_for(tp: Any) -> dict:
    origin = get_origin(tp)
    if origin is Literal:
        choices = get_args(tp)
        return {"type": type(choices[0]), "choices": choices}
    if origin in (tuple, list):
        args = [a for a in get_args(tp) if a is not Ellipsis]
        return {"type": args[0] if args else str, "nargs": "+"}
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in get_args(tp) if a is not type(None)]
        return _parser_for(args[0])
    return {"type": tp}


class _Parser(argparse.ArgumentParser):
    """argparse whose errors are one line (``cpjax VERB: error: ...``) and exit code 2, as ``main_guard``'s."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def build_parser(cls: type, description: str | None = None) -> argparse.ArgumentParser:
    parser = _Parser(description=description or cls.__doc__, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        name = "--" + f.name.replace("_", "-")
        help_ = f.metadata.get("help", "")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        if tp is bool:
            parser.add_argument(name, action=argparse.BooleanOptionalAction, default=default, help=help_)
            continue
        kw = _parser_for(tp)
        parser.add_argument(name, default=default, help=help_, **kw)
    return parser


def parse(cls: type[T], argv: list[str] | None = None, description: str | None = None) -> T:
    """Parse ``argv`` into an instance of the dataclass ``cls`` (then ``cls.__post_init__`` validates).

    Integers must fit a 32-bit JAX integer (seeds: ``0..2**31 - 1``) unless the field's metadata says
    ``"wide": True``.
    """
    ns = build_parser(cls, description).parse_args(argv)
    kwargs = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        v = getattr(ns, f.name)
        if get_origin(hints[f.name]) is tuple and v is not None:
            v = tuple(v)
        if not f.metadata.get("wide"):
            _check_number("--" + f.name.replace("_", "-"), f.name, v)
        kwargs[f.name] = v
    return cls(**kwargs)


def _check_number(flag: str, name: str, value: Any) -> None:
    """Refuse an int outside 32 bits (a seed outside ``0..2**31 - 1``), naming ``flag``."""
    from cpjax.limits import check_int32, check_seed

    for v in value if isinstance(value, tuple) else (value,):
        if isinstance(v, int) and not isinstance(v, bool):
            (check_seed if name == "seed" or name.endswith("_seed") else check_int32)(flag, v)


def coerce(v: str) -> Any:
    """A ``--set key=value`` value: int, float, bool, a comma-separated int tuple, else the string
    (:func:`with_overrides` then checks it against the field's type)."""
    for f in (int, float):
        try:
            return f(v)
        except ValueError:
            pass
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    if "," in v:
        try:
            return tuple(int(x) for x in v.split(","))
        except ValueError:
            return v
    return v


def parse_overrides(pairs: tuple[str, ...] | list[str]) -> dict:
    """``("lr=1e-4", "actor_hidden=64,64") -> {"lr": 1e-4, "actor_hidden": (64, 64)}``.

    Raises:
      ValueError: an entry without ``=``.
    """
    out = {}
    for kv in pairs:
        k, sep, v = kv.partition("=")
        if not sep or not k:
            raise ValueError(f"override {kv!r} is not of the form key=value")
        out[k] = coerce(v)
    return out


def _typed(key: str, tp: Any, v: Any) -> Any:
    """``v`` (from :func:`coerce`) as a value of the field type ``tp``, or ``ValueError`` naming ``key``."""
    import math

    origin = get_origin(tp)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if v is None and type(None) in get_args(tp):
            return v
        tp = next(a for a in get_args(tp) if a is not type(None))
        origin = get_origin(tp)
    bad = ValueError(f"--set {key}={v!r}: expected {getattr(tp, '__name__', None) or tp}")
    if origin is tuple:
        (elem, *_) = get_args(tp) or (Any,)
        items = v if isinstance(v, (tuple, list)) else (v,)
        return tuple(_typed(key, elem, x) if elem is not Any else x for x in items)
    if tp is bool:
        if isinstance(v, bool) or (isinstance(v, int) and v in (0, 1)):
            return bool(v)
        raise ValueError(f"--set {key}={v!r}: expected true or false")
    if tp is int:
        if isinstance(v, float) and math.isfinite(v) and v.is_integer():
            v = int(v)
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"--set {key}={v!r}: expected an integer")
        from cpjax.limits import check_int32, check_seed

        (check_seed if key == "seed" or key.endswith("_seed") else check_int32)(f"--set {key}", v)
        return v
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"--set {key}={v!r}: expected a number")
        if not math.isfinite(v):
            raise ValueError(f"--set {key}={v!r}: expected a finite number")
        return float(v)
    if tp is str:
        if not isinstance(v, str):
            raise bad
        return v
    return v


def with_overrides(cls: type[T], preset: dict, pairs: tuple[str, ...] | list[str], what: str) -> T:
    """``cls(**preset)`` after the ``--set key=value`` overrides (:func:`parse_overrides`), refusing keys
    that are not fields of the dataclass ``cls``, values not of a field's type (its type hint: a
    non-numeric size, a NaN learning rate) and, through ``cls.__post_init__``, values out of range.

    Raises:
      ValueError: naming the unknown keys and the allowed ones, or the key, its value and what is allowed.
    """
    values = {**preset, **parse_overrides(pairs)}
    valid = {f.name for f in dataclasses.fields(cls)}
    bad = sorted(set(values) - valid)
    if bad:
        raise ValueError(f"unknown {what} config keys {bad}; allowed: {sorted(valid)}")
    hints = typing.get_type_hints(cls)
    values = {k: _typed(k, hints[k], v) for k, v in values.items()}
    try:
        return cls(**values)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{what} config (--set): {e}") from None


class UserError(ValueError):
    """Bad input from the user: reported as one line, exit code 2."""


def main_guard(main: Any, argv: list[str] | None = None) -> Any:
    """Run a CLI ``main``: bad input (``ValueError``, a bad checkpoint, an unwritable path) becomes one
    line on stderr and exit code 2, Ctrl-C exit code 130; ``CPJAX_DEBUG=1`` shows the traceback."""
    import os
    import sys

    from cpjax.checkpoint import CheckpointError

    _SAID.clear()
    try:
        return main(argv)
    except KeyboardInterrupt:
        _say_interrupted()
        raise SystemExit(130) from None
    except (ValueError, CheckpointError, OSError) as e:
        if _wrapped_interrupt(e):
            _say_interrupted()
            raise SystemExit(130) from None
        if os.environ.get("CPJAX_DEBUG"):
            raise
        lines = str(e).strip().splitlines() or [type(e).__name__]
        more = " (CPJAX_DEBUG=1 shows the rest)" if len(lines) > 1 else ""
        print(f"error: {lines[0]}{more}", file=sys.stderr)
        raise SystemExit(2) from None
    except Exception as e:
        if _wrapped_interrupt(e):
            _say_interrupted()
            raise SystemExit(130) from None
        raise


_SAID = []


def _say_interrupted() -> None:
    import sys

    if not _SAID:  # once, whichever of the main thread and the Ctrl-C watcher gets here first
        _SAID.append(True)
        print("interrupted: finished steps are saved; re-run the same command to resume", file=sys.stderr, flush=True)


def _wrapped_interrupt(e: BaseException) -> bool:
    """Ctrl-C that landed inside a ``jax.pure_callback`` (native MuJoCo, the ALE games): JAX hands the
    ``KeyboardInterrupt`` back as a runtime error (or a ``ValueError``) holding the callback's traceback."""
    text = str(e)
    return "CpuCallback error" in text and "KeyboardInterrupt" in text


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

    from cpjax import distributed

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

    from cpjax import distributed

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
            from cpjax import distributed

            if distributed.process_count() > 1 and distributed.is_collective_failure(e):
                distributed.peer_left(e)
            raise

    try:  # the verb's import too: a Ctrl-C during it is an interruption like any other
        main_guard(run, rest)
    except SystemExit as e:
        if process and e.code == 130:
            _leave_now(130)
        if verb in DISTRIBUTED and e.code == 0 and ("-h" in rest or "--help" in rest):
            from cpjax import distributed

            print(distributed.help_text())
        if e.code and _in_child():  # skip JAX's shutdown barrier: the peers may be gone
            _leave_now(e.code if isinstance(e.code, int) else 1)
        raise
    except KeyboardInterrupt:  # a second Ctrl-C while the first one was being reported
        if process:
            _leave_now(130)
        raise
