"""Users' ``module:function`` factories (``--victim``, ``--env``, ``--divergence``): imported and called
inside one guard, and identified by what their code is.

A floor below everything that takes a factory (envs, zoo, the verbs); imports nothing from cpjax.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any


def import_factory(spec: str, flag: str = "--victim"):
    """``(module, function)`` that ``module:function`` names; an import that fails (missing, a syntax
    error, the module's own code raising) or a missing function is one ``ValueError`` naming ``flag``."""
    module, _, name = str(spec).partition(":")
    try:
        mod = importlib.import_module(module)
    except ImportError as e:
        raise ValueError(f"{flag} {spec}: cannot import module {module!r} ({e}); it must be importable "
                         "(installed, or run `python -m cpjax` from the folder that holds it)") from None
    except Exception as e:  # a syntax error, or the module's own code failing on import
        raise ValueError(f"{flag} {spec}: importing module {module!r} failed "
                         f"({type(e).__name__}: {one_line(e)})") from None
    if not callable(getattr(mod, name, None)):
        raise ValueError(f"{flag} {spec}: module {module!r} has no function {name!r}")
    return mod, getattr(mod, name)


def one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return text if len(text) <= 200 else text[:197] + "..."


def call_factory(spec: str, expected: str, n_out: int | None, *args: Any, flag: str = "--victim",
                 **kwargs: Any) -> Any:
    """Import and call a user's ``module:factory`` with ``args``; any failure (an import or syntax
    error, a wrong signature, an exception inside, ``None`` or the wrong number of things returned)
    becomes one ``ValueError`` naming ``flag``, the factory and ``expected`` (e.g. ``"factory(env) ->
    (policy, params)"``).

    Returns:
      the factory's ``n_out`` results as a tuple (``n_out=None``: its one result, refused if None).
    """
    import inspect

    _, factory = import_factory(spec, flag)
    try:
        inspect.signature(factory).bind(*args, **kwargs)
    except TypeError:
        raise ValueError(f"{flag} {spec}: the factory's signature is {spec.partition(':')[2]}"
                         f"{inspect.signature(factory)}; expected {expected}") from None
    except ValueError:  # no signature to read (a builtin): the call below tells
        pass
    try:
        out = factory(*args, **kwargs)
    except Exception as e:
        raise ValueError(f"{flag} {spec}: the factory raised {type(e).__name__}: {one_line(e)} "
                         f"(expected {expected})") from None
    if n_out is None:  # one object (an env, a function): only None is refused here
        if out is None:
            raise ValueError(f"{flag} {spec}: the factory returned None; expected {expected}")
        return out
    if not isinstance(out, (tuple, list)) or len(out) != n_out:
        got = "None" if out is None else (f"{len(out)} things" if isinstance(out, (tuple, list))
                                           else f"a {type(out).__name__}")
        raise ValueError(f"{flag} {spec}: the factory returned {got}; expected {expected}")
    return tuple(out)


def module_tree(mod: Any) -> list[tuple[str, bytes]]:
    """``[(module name, source bytes)]`` of ``mod`` and every module it imports, directly or not, that
    lives in the same source tree: the folder of ``mod``'s top-level package (or of ``mod`` itself, a
    top-level module), outside installed packages.  Found from the import statements, not from what
    happens to be imported, so the list is the same in every process."""
    import ast
    import importlib.util
    import sys

    top = sys.modules.get(mod.__name__.partition(".")[0])
    if getattr(top, "__file__", None):  # a package (its folder's parent) or a top-level module (its folder)
        root = Path(top.__file__).resolve().parent
        root = root.parent if Path(top.__file__).name == "__init__.py" else root
    elif list(getattr(top, "__path__", None) or []):  # a namespace package
        root = Path(list(top.__path__)[0]).resolve().parent
    elif getattr(mod, "__file__", None):
        root = Path(mod.__file__).resolve().parent
    else:
        return []
    installed = {Path(p).resolve() for p in (sys.prefix, sys.base_prefix, sys.exec_prefix)}

    def ours(path: str) -> Path | None:
        p = Path(path).resolve()
        inside = root in p.parents and not any(q in p.parents for q in installed)
        return p if inside and "site-packages" not in p.parts and "dist-packages" not in p.parts else None

    def spec_of(name: str):
        try:
            return importlib.util.find_spec(name)
        except (ImportError, ValueError, AttributeError):
            return None

    def origin(name: str) -> Path | None:
        spec = spec_of(name)
        if spec is None or not spec.origin or not spec.origin.endswith(".py"):
            return None
        return ours(spec.origin)

    def tree_of(top: str) -> bool:  # a top-level package or module of this tree (namespace packages too)
        spec = spec_of(top)
        places = [spec.origin] if spec is not None and spec.origin else list(getattr(spec, "submodule_search_locations", None) or [])
        return any(ours(p) for p in places if p)

    out, seen, todo = [], set(), [mod.__name__]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        if name != mod.__name__ and not tree_of(name.partition(".")[0]):
            continue  # another tree (an installed package): never imported here to look
        path = origin(name)
        if path is None:
            continue
        source = path.read_bytes()
        out.append((name, source))
        parts = name.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))  # the packages it runs on import
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        try:
            tree = ast.parse(source)
        except SyntaxError:
            continue  # the source is hashed; the import itself reports the error
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                todo.extend(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                try:
                    base = importlib.util.resolve_name("." * node.level + (node.module or ""), package) \
                        if node.level else node.module
                except (ImportError, ValueError):
                    continue
                if base:
                    todo.append(base)
                    todo.extend(f"{base}.{a.name}" for a in node.names if a.name != "*")
    return sorted(out)
