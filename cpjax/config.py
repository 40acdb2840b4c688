"""Parsing and override helpers every floor may use: a typed command line generated from a frozen
dataclass (one dataclass per experiment), ``--set key=value`` overrides checked against a config's
fields, and the guard that turns bad input into one line and exit code 2.

Each field becomes ``--field-name``; its type annotation gives the parser (``int``, ``float``,
``str``, ``bool`` as ``--flag/--no-flag``, ``tuple[float, ...]`` as a space-separated list,
``Literal[...]`` as choices) and ``field(metadata={"help": ...})`` its help text.

This module sits on the lowest floor with ``limits``: it imports nothing of cpjax above it.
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


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Appends ``(default: X)`` to a help line unless the line already says what its default is."""

    def _get_help_string(self, action: argparse.Action) -> str:
        help_ = action.help or ""
        return help_ if "default" in help_.lower() else super()._get_help_string(action)


class _Paragraphs(argparse.HelpFormatter):
    """Wraps each paragraph of the description on its own (a blank line between paragraphs)."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return "\n\n".join(super(_Paragraphs, self)._fill_text(p, width, indent) for p in text.split("\n\n"))


class _Deprecated(argparse.Action):
    """A hidden old spelling of a flag: does what the flag does, after one line saying the new spelling."""

    def __init__(self, option_strings, dest, canonical: str = "", inner: type = argparse._StoreAction, **kw):
        super().__init__(option_strings, dest, **kw)
        self.canonical = canonical
        self.inner = inner(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        import sys

        new = self.canonical if not (option_string or "").startswith("--no-") else "--no-" + self.canonical[2:]
        print(f"note: {option_string} is deprecated; use {new}", file=sys.stderr)
        self.inner(parser, namespace, values, option_string)


def flag_of(f: dataclasses.Field) -> str:
    """A config field's flag: its metadata's ``"flag"``, else ``--field-name``."""
    return f.metadata.get("flag") or "--" + f.name.replace("_", "-")


def flag(config: Any, name: str) -> str:
    """The flag of field ``name`` of the dataclass (or instance) ``config``: for error messages."""
    return flag_of(next(f for f in dataclasses.fields(config) if f.name == name))


def aliases_of(f: dataclasses.Field) -> tuple[str, ...]:
    """A field's hidden, deprecated spellings: its metadata's ``"aliases"`` and, when ``"flag"`` renames
    it, ``--field-name``."""
    own = "--" + f.name.replace("_", "-")
    return tuple(dict.fromkeys((*f.metadata.get("aliases", ()), *((own,) if flag_of(f) != own else ()))))


def _default(f: dataclasses.Field) -> Any:
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]


def _add_field(parser: argparse.ArgumentParser, f: dataclasses.Field, tp: Any, default: Any, help_: str) -> None:
    """``f``'s flag (and its hidden old spellings) on ``parser``."""
    name = flag_of(f)
    if tp is bool:
        action = parser.add_argument(name, action=argparse.BooleanOptionalAction, default=default, help=help_, dest=f.name)
        if "default" in help_.lower():  # the action appends "(default: ...)" itself; the line says it already
            action.help = help_
        for old in aliases_of(f):
            parser.add_argument(old, f"--no-{old[2:]}", action=_Deprecated, canonical=name, dest=f.name, nargs=0,
                                inner=_StoreBool, default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        return
    kw = _parser_for(tp)
    parser.add_argument(name, default=default, help=help_, dest=f.name, **kw)
    for old in aliases_of(f):
        parser.add_argument(old, action=_Deprecated, canonical=name, dest=f.name, default=argparse.SUPPRESS,
                            help=argparse.SUPPRESS, **kw)


def build_parser(cls: type, description: str | None = None) -> argparse.ArgumentParser:
    """The parser of the dataclass ``cls``: one flag per field (:func:`flag_of`), each old spelling
    (:func:`aliases_of`) a hidden alias that still works and says the new one."""
    parser = _Parser(description=description or cls.__doc__, formatter_class=_HelpFormatter)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        _add_field(parser, f, hints[f.name], _default(f), f.metadata.get("help", ""))
    return parser


def build_either_parser(primary: type, other: type, other_when: str,
                        description: str | None = None) -> argparse.ArgumentParser:
    """One parser for a verb whose flags are ``primary``'s, or ``other``'s where ``other_when`` holds
    (e.g. ``"--env torcs"``): every field of both once, no defaults filled in (the chosen config's own
    apply), each help line saying its default and, for ``other``'s own flags, that they are its."""
    parser = _Parser(description=description or primary.__doc__, formatter_class=_Paragraphs)
    hints = {**typing.get_type_hints(other), **typing.get_type_hints(primary)}
    first = {f.name: f for f in dataclasses.fields(primary)}
    second = {f.name: f for f in dataclasses.fields(other)}
    for name, f in {**first, **{k: v for k, v in second.items() if k not in first}}.items():
        help_ = f.metadata.get("help", "")
        if name not in first:
            help_ = f"{other_when} only: {help_}"
        said = "default" in help_.lower()
        if name in first and name in second and _default(first[name]) != _default(second[name]) and name != "env":
            help_ += ("" if said else f" (default: {_default(f)})") + f" ({other_when}: {_default(second[name])})"
        elif not said:
            help_ += f" (default: {_default(f)})"
        _add_field(parser, f, hints[name], argparse.SUPPRESS, help_)
    return parser


def parse_either(primary: type, other: type, argv: list[str] | None, use_other: typing.Callable[[dict], bool],
                 other_when: str, description: str | None = None) -> Any:
    """Parse ``argv`` with :func:`build_either_parser` into ``other`` where ``use_other(given flags)``,
    else ``primary``; a flag of the config not chosen is refused in one line.

    Raises:
      ValueError: a flag the chosen config does not take, naming it and ``other_when``.
    """
    given = vars(build_either_parser(primary, other, other_when, description).parse_args(argv))
    cls = other if use_other(given) else primary
    fields = {f.name: f for f in dataclasses.fields(cls)}
    foreign = [n for n in given if n not in fields]
    if foreign:
        owner = dataclasses.fields(other if cls is primary else primary)
        flags = [flag_of(f) for f in owner if f.name in foreign]
        where = f"only with {other_when}" if cls is primary else f"not with {other_when}"
        raise ValueError(f"{', '.join(flags)}: {'a flag' if len(flags) == 1 else 'flags'} {where}")
    return _instance(cls, given)


class _StoreBool(argparse.Action):
    """``--x`` stores True, ``--no-x`` False (the inner action of a deprecated boolean spelling)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, not (option_string or "").startswith("--no-"))


def parse(cls: type[T], argv: list[str] | None = None, description: str | None = None) -> T:
    """Parse ``argv`` into an instance of the dataclass ``cls`` (then ``cls.__post_init__`` validates).

    Integers must fit a 32-bit JAX integer (seeds: ``0..2**31 - 1``) unless the field's metadata says
    ``"wide": True``.
    """
    return _instance(cls, vars(build_parser(cls, description).parse_args(argv)))


def _instance(cls: type[T], values: dict) -> T:
    """``cls(**values)``: lists as tuples, integers checked against 32 bits (:func:`parse`)."""
    kwargs = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name not in values:
            continue
        v = values[f.name]
        if get_origin(hints[f.name]) is tuple and v is not None:
            v = tuple(v)
        if not f.metadata.get("wide"):
            _check_number(flag_of(f), f.name, v)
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

    _SAID.clear()
    try:
        return main(argv)
    except KeyboardInterrupt:
        _say_interrupted()
        raise SystemExit(130) from None
    except (ValueError, OSError) as e:  # a CheckpointError is a ValueError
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
