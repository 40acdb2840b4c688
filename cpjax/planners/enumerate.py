"""Planners: where candidate N-step attack sequences come from.

Every planner satisfies ``cpjax.types.Planner``: a static ``num_candidates`` K and ``horizon`` N,
``prepare(key, z, objective)`` (called once per decision) and ``candidate(prepared, i)`` that
returns the i-th sequence ``[N, *action_shape]``.  The two planners here are *lazy*: they ignore
the objective and produce candidates one index at a time, so the Critical Point attack can evaluate
A^N sequences in memory-bounded chunks without ever materialising them all.  The iterative planners
(``cem.CEM``, ``gradient.GradientPlanner``) search with the objective and return ``Scored``.

* ``Enumerate``: every sequence over a per-step action set of size A (K = A^N), decoded from the
  index in mixed radix (the first step is the most significant digit, like ``itertools.product``).
* ``RandomShooting``: K sequences sampled uniformly from the action space.

Per-step action sets: ``steering_grid`` (the paper's 0.01-granularity steering targets),
``grid_actions`` (a per-dimension grid), ``vertex_actions`` (the box's 2^d corners),
``sampled_actions`` (K uniform samples), ``discrete_actions`` (all n actions).
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.limits import check_memory
from cpjax.types import ActionSpace, Array, BoxSpace, DiscreteSpace, Objective, PLANNER_PROTOCOL, PRNGKey, PyTree, StaticArray


# ------------------------------------------------------------------------------ per-step action sets
def grid_actions(space: BoxSpace, per_dim: int) -> np.ndarray:
    """A regular grid with ``per_dim`` values per dimension: ``[per_dim ** act_dim, act_dim]``."""
    if per_dim < 2:
        raise ValueError(f"per_dim must be >= 2, got {per_dim}")
    axis = np.linspace(space.low, space.high, per_dim, dtype=np.float32)
    return np.array(list(itertools.product(axis, repeat=space.act_dim)), np.float32)


def steering_grid(step: float = 0.01) -> np.ndarray:
    """Steering targets from -1 to 1 at ``step`` granularity, inclusive: ``[201, 1]`` for 0.01."""
    n = int(round(2.0 / step)) + 1
    return np.linspace(-1.0, 1.0, n, dtype=np.float32)[:, None]


def vertex_actions(space: BoxSpace) -> np.ndarray:
    """The 2^act_dim corners of the action box: ``[2 ** act_dim, act_dim]``."""
    return grid_actions(space, 2)


def sampled_actions(key: PRNGKey, space: BoxSpace, k: int) -> np.ndarray:
    """``k`` uniform samples from the box (fixed once, by ``key``): ``[k, act_dim]``."""
    return np.asarray(
        jax.random.uniform(key, (k, space.act_dim), minval=space.low, maxval=space.high), np.float32
    )


def discrete_actions(space: DiscreteSpace) -> np.ndarray:
    """All ``n`` discrete actions: ``[n]`` int32."""
    return np.arange(space.n, dtype=np.int32)


def action_set(space: ActionSpace, kind: str = "grid", size: int | None = None, key: PRNGKey | None = None) -> np.ndarray:
    """A per-step action set by name.

    Args:
      kind: ``grid`` (``size`` values per dimension, default 11), ``vertices``, ``samples``
        (``size`` uniform samples, default 64), ``steering`` (``size`` values evenly spaced in
        [-1, 1], default 201 = the paper's 0.01 granularity; 1-D boxes only). Discrete spaces
        always enumerate all actions.
    """
    kinds = ("grid", "vertices", "samples", "steering")
    if kind not in kinds:
        raise ValueError(f"unknown action set {kind!r}; allowed: {', '.join(kinds)}")
    if isinstance(space, DiscreteSpace):
        return discrete_actions(space)
    rows = action_set_count(space, kind, size)
    # the grid is built through itertools.product: a tuple of float32 scalars per row
    per_row = 64 + 40 * space.act_dim if kind in ("grid", "vertices") else 16 * space.act_dim  # + copies
    check_memory(f"the {kind} action set of {rows:.3g} actions (size {size or 'default'}, act_dim {space.act_dim})",
                 rows * per_row, "lower --action-set-size or choose another --action-set")
    if kind == "grid":
        return grid_actions(space, size or 11)
    if kind == "vertices":
        return vertex_actions(space)
    if kind == "samples":
        return sampled_actions(key if key is not None else jax.random.key(0), space, size or 64)
    if kind == "steering":
        if space.act_dim != 1:
            raise ValueError(f"the steering set is for 1-D actions, this space has act_dim={space.act_dim}")
        return steering_grid(2.0 / (size - 1) if size else 0.01)
    raise AssertionError(kind)


def action_set_count(space: ActionSpace, kind: str = "grid", size: int | None = None) -> int:
    """How many actions :func:`action_set` returns, computed without building them."""
    if isinstance(space, DiscreteSpace):
        return int(space.n)
    if kind == "grid":
        return int(size or 11) ** int(space.act_dim)
    if kind == "vertices":
        return 2 ** int(space.act_dim)
    if kind == "samples":
        return int(size or 64)
    return int(size or 201)  # steering


# -------------------------------------------------------------------------------------------- planners
@dataclasses.dataclass(frozen=True, init=False)
class Enumerate:
    """Every N-step sequence over a per-step action set: K = A ** N candidates.

    A frozen dataclass compared by value (the action set held as a ``StaticArray``), so equal
    planners share a compilation.

    Args:
      actions: the per-step action set ``[A, *action_shape]``.
      horizon: N.
    """

    protocol_version: ClassVar[int] = PLANNER_PROTOCOL  # cpjax.types.Planner's version: prepare(key, z, objective)

    table: StaticArray
    horizon: int

    def __init__(self, actions: np.ndarray, horizon: int):
        if horizon < 1:
            raise ValueError(f"horizon N must be >= 1, got {horizon}")
        object.__setattr__(self, "table", StaticArray.of(actions))
        object.__setattr__(self, "horizon", int(horizon))
        k = self.num_actions**self.horizon
        if k >= 2**31:
            raise ValueError(
                f"K = {self.num_actions}^{self.horizon} = {k} candidates does not fit an int32 index; "
                "use a coarser action set, a smaller N, or RandomShooting"
            )

    @property
    def actions(self) -> np.ndarray:
        """The per-step action set ``[A, *action_shape]`` (read-only)."""
        return self.table.array

    @property
    def num_actions(self) -> int:
        return self.table.shape[0]

    @property
    def num_candidates(self) -> int:
        return self.num_actions**self.horizon

    def prepare(self, key: PRNGKey, z: PyTree, objective: Objective | None = None) -> Array:
        del key, z, objective
        return jnp.asarray(self.actions)

    def digits(self, i: Array) -> Array:
        """Mixed-radix digits of index ``i``: ``[N]`` int32, most significant first."""
        powers = self.num_actions ** np.arange(self.horizon - 1, -1, -1, dtype=np.int64)
        return ((i // jnp.asarray(powers, jnp.int32)) % self.num_actions).astype(jnp.int32)

    def candidate(self, prepared: Array, i: Array) -> Array:
        return prepared[self.digits(i)]


@dataclasses.dataclass(frozen=True)
class RandomShooting:
    """K sequences sampled uniformly from the action space, fresh at every decision."""

    protocol_version: ClassVar[int] = PLANNER_PROTOCOL  # cpjax.types.Planner's version: prepare(key, z, objective)

    space: ActionSpace
    horizon: int
    num_candidates: int

    def __post_init__(self):
        if self.horizon < 1 or self.num_candidates < 1:
            raise ValueError(f"need horizon >= 1 and num_candidates >= 1, got {self.horizon}, {self.num_candidates}")
        object.__setattr__(self, "horizon", int(self.horizon))
        object.__setattr__(self, "num_candidates", int(self.num_candidates))

    def prepare(self, key: PRNGKey, z: PyTree, objective: Objective | None = None) -> Array:
        del z, objective
        keys = jax.random.split(key, self.num_candidates * self.horizon)
        seq = jax.vmap(self.space.sample)(keys)
        return seq.reshape((self.num_candidates, self.horizon) + self.space.shape)

    def candidate(self, prepared: Array, i: Array) -> Array:
        return prepared[i]
