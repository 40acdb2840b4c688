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
UPPER = ("cpjax.studies", "cpjax.zoo", "cpjax.cli", "experiments")  # the floors above the library
LIBRARY = ("attacks", "agents", "envs", "models", "planners", "divergences.py", "types.py",
           "checkpoint.py", "evaluation.py", "plotting.py", "sharding.py", "limits.py", "factories.py")


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports, at the top or inside a function."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


def _files(*parts: str) -> list[Path]:
    out = []
    for p in parts:
        path = PACKAGE / p
        out += sorted(path.rglob("*.py")) if path.is_dir() else [path]
    return out


def _offenders(files: list[Path], forbidden: tuple[str, ...]) -> list[str]:
    return [f"{f.relative_to(PACKAGE.parent)} imports {m}" for f in files for m in sorted(_imports(f))
            if any(m == x or m.startswith(x + ".") for x in forbidden)]


def test_the_library_never_imports_studies_the_zoo_or_the_cli():
    assert _offenders(_files(*LIBRARY), UPPER) == []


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
    """``limits`` (size checks) and ``factories`` (users' factories) sit below every floor that uses them."""
    assert _offenders(_files("limits.py", "factories.py"), ("cpjax",)) == []
