"""The house's floors: each imports only the floors below it (STYLE.md), and the helpers that were
on the wrong floor (``obs_box``, the reward-based divergence) are where they belong."""

from __future__ import annotations

import ast
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from cpjax import divergences as dv
from cpjax.attacks.box import obs_box

PACKAGE = Path(__file__).resolve().parents[1] / "cpjax"
LOWEST = ("limits.py", "factories.py", "config.py", "distributed.py")  # below every floor: they import (almost) nothing of cpjax
LIBRARY = ("attacks", "agents", "envs", "models", "planners", "divergences.py", "types.py",
           "checkpoint.py", "evaluation.py", "plotting.py", "sharding.py")
# each floor and the floors above it, which it may never import (docs/architecture.md)
ABOVE = {
    "library": ("cpjax.zoo", "cpjax.protocol", "cpjax.studies", "cpjax.cli", "experiments"),
    "zoo": ("cpjax.protocol", "cpjax.studies", "cpjax.cli", "experiments"),
    "protocol": ("cpjax.studies", "cpjax.cli", "experiments"),
    "studies": ("cpjax.cli", "experiments"),
}


def _module_of(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _imports_in(tree: ast.AST, package: str = "cpjax") -> set[str]:
    """Every module ``tree`` imports: at the top, inside any function or class body (``ast.walk`` visits
    them all), relative imports resolved against the ``package`` the file is in, and
    ``importlib.import_module`` / ``__import__`` called on a string."""
    names = set()
    package = package.split(".")
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[:len(package) - node.level + 1] + ([base] if base else []))
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Call):
            f = node.func
            fname = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if fname in ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant) \
                    and isinstance(node.args[0].value, str):
                names.add(node.args[0].value)
    return names


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports, at the top or inside a function."""
    package = _module_of(path) if path.name == "__init__.py" else _module_of(path).rpartition(".")[0]
    return _imports_in(ast.parse(path.read_text()), package)


def _files(*parts: str) -> list[Path]:
    out = []
    for p in parts:
        path = PACKAGE / p
        out += sorted(path.rglob("*.py")) if path.is_dir() else [path]
    return out


def _bad(names: set[str], forbidden: tuple[str, ...]) -> list[str]:
    return sorted(m for m in names if any(m == x or m.startswith(x + ".") for x in forbidden))


def _offenders(files: list[Path], forbidden: tuple[str, ...]) -> list[str]:
    return [f"{f.relative_to(PACKAGE.parent)} imports {m}" for f in files for m in _bad(_imports(f), forbidden)]


def test_the_detector_sees_imports_inside_functions_relative_ones_and_by_name():
    for source in ("def f():\n    from cpjax.studies.sweep import sweep_main", "class A:\n    def m(self):\n        import cpjax.cli",
                   "from ..studies import sweep", "from ..cli import main", "importlib.import_module('cpjax.studies.sweep')",
                   "def f():\n    return __import__('cpjax.cli')"):
        assert _bad(_imports_in(ast.parse(source), "cpjax.protocol"), ("cpjax.studies", "cpjax.cli")), source
    for source in ("from cpjax.protocol.study import Study", "from . import stats", "import_module(name)"):
        assert not _bad(_imports_in(ast.parse(source), "cpjax.protocol"), ("cpjax.studies", "cpjax.cli")), source


def test_the_library_never_imports_the_zoo_the_protocol_the_studies_or_the_cli():
    assert _offenders(_files(*LIBRARY), ABOVE["library"]) == []


def test_the_zoo_never_imports_the_protocol_the_studies_or_the_cli():
    assert _offenders(_files("zoo.py"), ABOVE["zoo"]) == []


def test_the_protocol_never_imports_a_verb_or_the_cli():
    assert _offenders(_files("protocol"), ABOVE["protocol"]) == []


def test_no_verb_imports_the_cli_or_another_verb():
    """Verbs compose the floors below them; what two verbs share lives on a floor (``cpjax.protocol``,
    ``cpjax.config``), never in one of them."""
    verbs = _files("studies")
    assert _offenders(verbs, ABOVE["studies"]) == []
    assert [f"{f.relative_to(PACKAGE.parent)} imports {m}" for f in verbs for m in _bad(_imports(f), ("cpjax.studies",))
            if m != _module_of(f) and not m.startswith(_module_of(f) + ".")] == []


def _verb_table() -> dict:
    """``cli.VERBS`` read off cli.py's source (importing nothing)."""
    tree = ast.parse((PACKAGE / "cli.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.AnnAssign) and getattr(node.target, "id", "") == "VERBS":
            return ast.literal_eval(node.value)
    raise AssertionError("cli.py has no VERBS table")


def test_the_verb_table_points_into_the_studies_and_the_cli_imports_only_the_lowest_floor():
    table = _verb_table()
    assert len(table) >= 15
    for verb, (module, function, _) in table.items():
        assert module.startswith("cpjax.studies."), (verb, module)
        path = PACKAGE.parent / (module.replace(".", "/") + ".py")
        defined = {n.name for n in ast.parse(path.read_text()).body if isinstance(n, ast.FunctionDef)}
        assert function in defined, (verb, module, function)
    cli = _imports(PACKAGE / "cli.py")
    assert _bad(cli, ("cpjax",)) == _bad(cli, ("cpjax.config", "cpjax.distributed")) != []


def test_the_studies_hold_only_verbs():
    """Every module of ``cpjax/studies/`` is a verb of the table, a ``python -m`` command or a script's
    command (``experiments/``): nothing reusable (a trainer, an env, an episode driver) hides among them."""
    commands = {m for m, _, _ in _verb_table().values()}
    commands |= {m for p in (PACKAGE.parent / "experiments").glob("*.py") for m in _imports(p)}
    others = [f.name for f in _files("studies") if f.name != "__init__.py" and _module_of(f) not in commands
              and 'if __name__ == "__main__":' not in f.read_text()]
    assert others == []


def test_attacks_know_no_concrete_env():
    assert _offenders(_files("attacks"), ("cpjax.envs",)) == []


# ----------------------------------------------------------- no script imports another script
ROOT = PACKAGE.parent
SCRIPT_DIRS = ("experiments", "benchmarks")
_LOADERS = {"import_module", "__import__", "spec_from_file_location", "SourceFileLoader", "run_path",
            "run_module", "exec_module", "load_source"}


def _script_names() -> set[str]:
    """What importing a script could be spelled as: the folders and every script's stem."""
    return set(SCRIPT_DIRS) | {p.stem for d in SCRIPT_DIRS for p in (ROOT / d).glob("*.py")}


def _script_imports(source: str) -> list[str]:
    """How ``source`` reaches a script: an import of one, a loader called on one, any ``sys.path`` edit."""
    names = _script_names()
    mentions = lambda node: [c.value for c in ast.walk(node) if isinstance(c, ast.Constant)  # noqa: E731
                             and isinstance(c.value, str) and any(n in c.value for n in SCRIPT_DIRS)]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [f"import {a.name}" for a in node.names if a.name.split(".")[0] in names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in names:
            found.append(f"from {node.module} import ...")
        elif isinstance(node, ast.Call):
            f = node.func
            fname = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if fname in _LOADERS and (mentions(node) or any(
                    isinstance(a, ast.Constant) and str(a.value).split(".")[0] in names for a in node.args)):
                found.append(f"{fname}(...) of a script")
        elif isinstance(node, ast.Attribute) and node.attr == "path" and getattr(node.value, "id", "") == "sys":
            found.append("sys.path")
    return found


def test_the_detector_sees_each_way_of_importing_a_script():
    for source in ("import experiments.sweep_delta", "from train_antagonist import make_env",
                   "import benchmarks.scaling as s", "importlib.import_module('experiments.train_antagonist')",
                   "importlib.util.spec_from_file_location('t', ROOT / 'experiments' / 'train_antagonist.py')",
                   "runpy.run_path(str(ROOT / 'benchmarks/scaling.py'))", "sys.path.insert(0, 'experiments')",
                   "import sys\nsys.path.append(str(here))"):
        assert _script_imports(source), source
    for source in ("from cpjax.studies.sweep import sweep_main", "import fakes",
                   "runpy.run_path(str(ROOT / 'examples' / 'custom_planner.py'))", "x = 'experiments/'"):
        assert not _script_imports(source), source


def test_no_script_imports_another_script():
    files = [p for d in ("experiments", "benchmarks", "tests", "examples", "cpjax") for p in sorted((ROOT / d).rglob("*.py"))]
    assert len(files) > 50
    bad = [f"{p.relative_to(ROOT)}: {how}" for p in files if p.name != "test_layers.py"
           for how in _script_imports(p.read_text())]
    assert bad == []


def test_obs_box_reads_the_env_or_is_unbounded():
    class Boxed:
        obs_low, obs_high = np.array([-1.0, 0.0]), np.array([1.0, np.inf])

    low, high = obs_box(Boxed())
    assert low.dtype == high.dtype == jnp.float32
    np.testing.assert_array_equal(low, [-1.0, 0.0])
    np.testing.assert_array_equal(high, [1.0, np.inf])
    low, high = obs_box(object())
    assert float(low) == -np.inf and float(high) == np.inf


def _obs(dim: int, **entries: float) -> jnp.ndarray:
    obs = np.zeros(dim, np.float32)
    for i, v in entries.items():
        obs[int(i[1:])] = v
    return jnp.asarray(obs)


def test_reward_divergences_are_minus_brax_reward_read_off_the_observation():
    T = dv.reward_divergence("InvertedPendulum")
    assert T is dv.get_divergence("inverted_pendulum", "reward")
    assert float(T(_obs(4, i1=0.1))) == -1.0 and float(T(_obs(4, i1=-0.3))) == 0.0
    T = dv.reward_divergence("Hopper-v4")
    assert float(T(_obs(11, i0=1.25, i5=2.0))) == pytest.approx(-3.0)  # forward reward 2, healthy 1
    assert float(T(_obs(11, i0=0.6, i5=2.0))) == pytest.approx(-2.0)  # fallen: no healthy bonus
    T = dv.reward_divergence("walker2d")
    assert float(T(_obs(17, i0=1.25, i8=1.5))) == pytest.approx(-2.5)
    assert float(T(_obs(17, i0=2.1, i8=1.5))) == pytest.approx(-1.5)
    T = dv.reward_divergence("HalfCheetah")
    assert float(T(_obs(17, i8=4.0))) == pytest.approx(-4.0)
    with pytest.raises(ValueError, match="no reward-based divergence for env 'driving'.*hopper"):
        dv.reward_divergence("driving")


def test_the_lowest_floor_imports_nothing_of_cpjax():
    """``limits`` (size checks), ``factories`` (users' factories) and ``config`` (parsing, overrides) sit
    below every floor that uses them; ``config`` checks numbers with ``limits``."""
    # the process group (cpjax.distributed) too, so the library's sharding and checkpoints may use it
    assert _offenders(_files("limits.py", "factories.py", "distributed.py"), ("cpjax",)) == []
    assert _offenders(_files("config.py"), ("cpjax",)) == _offenders(_files("config.py"), ("cpjax.limits",)) != []


def test_no_module_is_over_500_lines():
    """One job per module: a file past 500 lines is split along its seams (docs/architecture.md)."""
    long = {str(p.relative_to(ROOT)): n for p in sorted(PACKAGE.rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > 500}
    assert long == {}
