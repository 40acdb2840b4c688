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
           "checkpoint.py", "evaluation.py", "plotting.py", "sharding.py")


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
