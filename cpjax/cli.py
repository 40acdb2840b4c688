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


def build_parser(cls: type, description: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=description or cls.__doc__, formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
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
    """Parse ``argv`` into an instance of the dataclass ``cls`` (then ``cls.__post_init__`` validates)."""
    ns = build_parser(cls, description).parse_args(argv)
    kwargs = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        v = getattr(ns, f.name)
        if get_origin(hints[f.name]) is tuple and v is not None:
            v = tuple(v)
        kwargs[f.name] = v
    return cls(**kwargs)


def coerce(v: str) -> Any:
    """A ``--set key=value`` value: int, float, bool, a comma-separated int tuple, else the string."""
    for f in (int, float):
        try:
            return f(v)
        except ValueError:
            pass
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    if "," in v:
        return tuple(int(x) for x in v.split(","))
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


def with_overrides(cls: type[T], preset: dict, pairs: tuple[str, ...] | list[str], what: str) -> T:
    """``cls(**preset)`` after the ``--set key=value`` overrides (:func:`parse_overrides`), refusing keys
    that are not fields of the dataclass ``cls``.

    Raises:
      ValueError: naming the unknown keys and the allowed ones.
    """
    values = {**preset, **parse_overrides(pairs)}
    valid = {f.name for f in dataclasses.fields(cls)}
    bad = sorted(set(values) - valid)
    if bad:
        raise ValueError(f"unknown {what} config keys {bad}; allowed: {sorted(valid)}")
    return cls(**values)


class UserError(ValueError):
    """Bad input from the user: reported as one line, exit code 2."""


def main_guard(main: Any, argv: list[str] | None = None) -> Any:
    """Run a CLI ``main``: bad input (``ValueError``, a bad checkpoint, an unwritable path) becomes one
    line on stderr and exit code 2, Ctrl-C exit code 130; ``CPJAX_DEBUG=1`` shows the traceback."""
    import os
    import sys

    from cpjax.checkpoint import CheckpointError

    try:
        return main(argv)
    except KeyboardInterrupt:
        print("interrupted: finished steps are saved; re-run the same command to resume", file=sys.stderr)
        raise SystemExit(130) from None
    except (ValueError, CheckpointError, OSError) as e:
        if os.environ.get("CPJAX_DEBUG"):
            raise
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None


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


def main(argv: list[str] | None = None) -> None:
    """``cpjax VERB [flags]``: one verb per study; ``cpjax VERB --help`` lists a verb's flags."""
    import importlib
    import sys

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
    fn = getattr(importlib.import_module(module), function)
    sys.argv[0] = f"cpjax {verb}"
    main_guard(fn, rest)
