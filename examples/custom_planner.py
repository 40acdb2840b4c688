"""A planner written outside cpjax: every bang-bang sequence, then a local search around the best.

    python examples/custom_planner.py              # driving DDPG victim, learned model, N = 2
    python examples/custom_planner.py --states 2

Nothing in cpjax knows this class.  It satisfies ``cpjax.types.Planner``: ``prepare`` receives the
attack's objective (the DAM of one sequence, built from the parameters of the call), searches with
it and returns ``Scored``, so the attack selects among its sequences without scoring them again.
The script compares it with enumerating a 21-value steering grid (441 sequences) at a few states.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from cpjax import zoo
from cpjax.attacks.critical_point import CPParams, CriticalPoint
from cpjax.config import parse
from cpjax.planners.enumerate import vertex_actions
from cpjax.types import Scored


class BangBangThenLocal:
    """All (2^act_dim)^N corner sequences of the box, then ``local`` Gaussian perturbations of the best."""

    protocol_version = 2  # the version of cpjax.types.Planner it follows: prepare(key, z, objective)

    def __init__(self, space, horizon: int, local: int = 32, radius: float = 0.25):
        corners = vertex_actions(space)
        self.space, self.horizon, self.local, self.radius = space, horizon, local, radius
        self.corner_seqs = np.array(list(itertools.product(corners, repeat=horizon)), np.float32)
        self.num_candidates = len(self.corner_seqs) + local

    def prepare(self, key, z, objective):
        corners = jnp.asarray(self.corner_seqs)  # [C, N, act_dim]
        dams = jax.vmap(objective)(corners)
        best = corners[jnp.argmax(dams)]
        near = self.space.clip(best + self.radius * jax.random.normal(key, (self.local, *best.shape)))
        return Scored(jnp.concatenate([corners, near]), jnp.concatenate([dams, jax.vmap(objective)(near)]))

    def candidate(self, prepared, i):
        return prepared.candidates[i]


@dataclass(frozen=True)
class ExampleConfig:
    """Compare a custom planner with enumeration on the driving victim."""

    states: int = field(default=4, metadata={"help": "states along the victim's trajectory"})
    n: int = field(default=2, metadata={"help": "attack steps N"})
    m: int = field(default=3, metadata={"help": "look-ahead M"})
    seed: int = field(default=0, metadata={"help": "episode seed"})


def main(argv: list[str] | None = None) -> list[dict]:
    cfg = parse(ExampleConfig, argv)
    s = zoo.build_cp_attack("driving", predictor="model", n=cfg.n, m=cfg.m, action_set_size=21, perturbation="force")
    grid = s.scheduler
    custom = CriticalPoint(grid.cfg, grid.predictor, grid.policy, grid.divergence,
                           BangBangThenLocal(s.env.action_space, cfg.n))
    params = CPParams(delta=jnp.float32(0.0), predictor=s.predictor_params)

    @jax.jit
    def both(key, state, obs):
        return (grid.plan(params, key, state, obs, s.victim_params).score,
                custom.plan(params, key, state, obs, s.victim_params))

    obs, state = s.env.reset(jax.random.key(cfg.seed), s.env_params)
    step = jax.jit(lambda st, o: s.env.step(jax.random.key(0), st, s.policy.act(s.victim_params, o), s.env_params)[:2])
    rows = []
    for i in range(cfg.states):
        g, dec = both(jax.random.key(i), state, obs)
        rows.append({"t": 5 * i, "grid_dam": float(g), "custom_dam": float(dec.score), "plan": np.asarray(dec.plan).ravel().tolist()})
        print(f"t={5 * i:3d}  grid (441 seqs) DAM {float(g):.4f}   custom ({custom.planner.num_candidates} seqs) "
              f"DAM {float(dec.score):.4f}  plan {np.round(np.asarray(dec.plan).ravel(), 2)}")
        for _ in range(5):
            obs, state = step(state, obs)
    return rows


if __name__ == "__main__":
    main()
