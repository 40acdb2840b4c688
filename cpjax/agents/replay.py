"""A fixed-size replay buffer as a pure pytree of ``jnp`` arrays (a ring buffer)."""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.limits import check_memory
from cpjax.types import Array, PRNGKey, PyTree

__all__ = ["ReplayBuffer", "replay_init", "replay_add", "replay_sample"]


@flax.struct.dataclass
class ReplayBuffer:
    data: Any  # pytree, every leaf [capacity, ...]
    ptr: Array  # int32 next slot to write
    size: Array  # int32 number of valid slots (<= capacity)

    @property
    def capacity(self) -> int:
        return jax.tree_util.tree_leaves(self.data)[0].shape[0]


def replay_init(example: PyTree, capacity: int) -> ReplayBuffer:
    """An empty buffer whose items look like ``example`` (one unbatched transition)."""
    if capacity < 1:
        raise ValueError(f"replay buffer capacity must be >= 1, got {capacity}")
    per_item = sum(int(np.prod(jnp.shape(x))) * jnp.asarray(x).dtype.itemsize for x in jax.tree_util.tree_leaves(example))
    check_memory(f"a replay buffer of {capacity} transitions", capacity * per_item, "lower buffer_size")
    data = jax.tree_util.tree_map(
        lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype), example
    )
    return ReplayBuffer(data=data, ptr=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def replay_add(buf: ReplayBuffer, items: PyTree) -> ReplayBuffer:
    """Append a batch, overwriting the oldest entries once full.

    Args:
      items: pytree like the example with a leading ``[n]`` axis, ``n <= capacity``.
    """
    cap = buf.capacity
    n = jax.tree_util.tree_leaves(items)[0].shape[0]
    idx = (buf.ptr + jnp.arange(n)) % cap
    data = jax.tree_util.tree_map(lambda d, x: d.at[idx].set(x.astype(d.dtype)), buf.data, items)
    return ReplayBuffer(data=data, ptr=(buf.ptr + n) % cap, size=jnp.minimum(buf.size + n, cap))


def replay_sample(buf: ReplayBuffer, key: PRNGKey, n: int) -> PyTree:
    """``n`` items drawn uniformly with replacement from the valid slots (``size`` must be > 0).

    Returns:
      pytree like the example with a leading ``[n]`` axis.
    """
    idx = jax.random.randint(key, (n,), 0, jnp.maximum(buf.size, 1))
    return jax.tree_util.tree_map(lambda d: d[idx], buf.data)
