"""Running mean/variance of observations, as a pure pytree (part of a learner's train state)."""

from __future__ import annotations

import flax.struct
import jax.numpy as jnp

from cpjax.types import Array

__all__ = ["RunningMeanStd", "init_running_stats", "update_running_stats", "normalize"]

STD_EPS = 1e-8


@flax.struct.dataclass
class RunningMeanStd:
    count: Array  # float32 scalar, number of samples seen
    mean: Array  # [obs_dim]
    var: Array  # [obs_dim] population variance

    @property
    def std(self) -> Array:
        return jnp.sqrt(self.var + STD_EPS)


def init_running_stats(obs_dim: int) -> RunningMeanStd:
    """Empty statistics: mean 0, var 1, count 0 (normalising is then the identity)."""
    return RunningMeanStd(count=jnp.zeros(()), mean=jnp.zeros((obs_dim,)), var=jnp.ones((obs_dim,)))


def update_running_stats(stats: RunningMeanStd, batch: Array) -> RunningMeanStd:
    """Merge a batch into the statistics (Chan et al. parallel update).

    Args:
      stats: current statistics.
      batch: ``[N, obs_dim]`` (any leading axes are flattened).
    """
    x = jnp.reshape(batch, (-1, stats.mean.shape[-1]))
    n_b = jnp.asarray(x.shape[0], jnp.float32)
    mean_b = jnp.mean(x, axis=0)
    var_b = jnp.var(x, axis=0)
    n = stats.count + n_b
    delta = mean_b - stats.mean
    mean = stats.mean + delta * (n_b / n)
    # before any data var is a placeholder 1: weight it by count 0
    m2 = stats.var * stats.count + var_b * n_b + delta**2 * stats.count * n_b / n
    return RunningMeanStd(count=n, mean=mean, var=m2 / n)


def normalize(stats: RunningMeanStd, obs: Array) -> Array:
    """``(obs - mean) / std``; obs ``[..., obs_dim]``."""
    return (obs - stats.mean) / stats.std
