"""The cross-entropy method (CEM) as a Critical Point planner, for continuous action boxes.

At each decision CEM keeps a diagonal Gaussian over N-step sequences ``[N, act_dim]``, starting at
the centre of the box with ``init_std`` (in half-widths of the box).  For ``iterations`` rounds it
samples ``population`` sequences, clips them into the box, scores them with the attack's objective
(the DAM) and refits the Gaussian to the ``elites`` best, smoothed by ``smoothing``.  Every sequence
it scored is returned (``Scored``): K = iterations * population, so the attack picks the best one CEM
ever visited and never re-scores it.  Cost: K rollouts of M steps (K * M candidate-steps).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from cpjax.types import Array, BoxSpace, Objective, PLANNER_PROTOCOL, PRNGKey, PyTree, Scored


class CEM:
    """Cross-entropy search over N-step sequences in a box.

    Args:
      space: the victim's ``BoxSpace``.
      horizon: N.
      population: sequences sampled per round.
      elites: the best sequences the Gaussian is refitted to (<= population).
      iterations: rounds; K = iterations * population.
      init_std: the initial standard deviation, in half-widths of the box.
      min_std: a floor on the standard deviation, in half-widths (keeps exploring).
      smoothing: weight of the old mean / std in each refit (0: replace them).
    """

    protocol_version = PLANNER_PROTOCOL  # cpjax.types.Planner's version: prepare(key, z, objective)

    def __init__(
        self,
        space: BoxSpace,
        horizon: int,
        population: int = 64,
        elites: int = 8,
        iterations: int = 4,
        init_std: float = 1.0,
        min_std: float = 0.02,
        smoothing: float = 0.0,
    ):
        if not isinstance(space, BoxSpace):
            raise ValueError(f"CEM searches a continuous box; got {type(space).__name__} (use Enumerate)")
        if horizon < 1 or population < 2 or iterations < 1:
            raise ValueError(
                f"need horizon >= 1, population >= 2, iterations >= 1; got {horizon}, {population}, {iterations}"
            )
        if not 1 <= elites <= population:
            raise ValueError(f"elites must be in [1, population={population}], got {elites}")
        if init_std <= 0 or min_std < 0 or not 0 <= smoothing < 1:
            raise ValueError(f"need init_std > 0, min_std >= 0, 0 <= smoothing < 1; got {init_std}, {min_std}, {smoothing}")
        self.space = space
        self.horizon = int(horizon)
        self.population = int(population)
        self.elites = int(elites)
        self.iterations = int(iterations)
        self.num_candidates = self.iterations * self.population
        half = (space.high - space.low) / 2.0
        self.centre = (space.high + space.low) / 2.0
        self.init_std = float(init_std) * half
        self.min_std = float(min_std) * half
        self.smoothing = float(smoothing)

    def prepare(self, key: PRNGKey, z: PyTree, objective: Objective | None = None) -> Scored:
        """Runs CEM with ``objective``; returns every scored sequence ``[K, N, act_dim]`` and its DAM."""
        del z
        if objective is None:
            raise ValueError("CEM needs the attack's objective: prepare(key, z, objective)")
        shape = (self.horizon, self.space.act_dim)
        score = jax.vmap(objective)

        def round_(carry, k):
            mean, std = carry
            seqs = self.space.clip(mean + std * jax.random.normal(k, (self.population, *shape)))
            dams = score(seqs)
            dams = jnp.where(jnp.isnan(dams), -jnp.inf, dams)
            elite = seqs[jax.lax.top_k(dams, self.elites)[1]]
            w = self.smoothing
            mean = w * mean + (1 - w) * elite.mean(0)
            std = jnp.maximum(w * std + (1 - w) * elite.std(0), self.min_std)
            return (mean, std), (seqs, dams)

        init = (jnp.full(shape, self.centre, jnp.float32), jnp.full(shape, self.init_std, jnp.float32))
        _, (seqs, dams) = jax.lax.scan(round_, init, jax.random.split(key, self.iterations))
        return Scored(seqs.reshape((self.num_candidates, *shape)), dams.reshape(self.num_candidates))

    def candidate(self, prepared: Scored, i: Array) -> Array:
        return prepared.candidates[i]
