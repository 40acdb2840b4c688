"""The protocol's study with the Python-loop episode driver (:class:`cpjax.attacks.host_episode.HostEpisode`),
for environments that cannot be jitted (the real TORCS, the ALE games) and CP with native MuJoCo forks.

``HostStudy`` is :class:`cpjax.protocol.study.Study` with that driver in place of the jitted one, so
the protocol (tuning / test seeds, the matched random-timing control, the summaries and tests) is
the very same code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.attacks.baselines import MatchedTiming
from cpjax.attacks.episode import AttackParams, EpisodeConfig, EpisodeMetrics, NoAttack
from cpjax.attacks.host_episode import HostEpisode
from cpjax.protocol.study import Study
from cpjax.types import Env


class _HostBatch:
    """A ``HostEpisode`` behind the jitted driver's batch signature (what ``Study`` calls)."""

    def __init__(self, episode: HostEpisode, on_episode: Callable[[int, EpisodeMetrics], None] | None = None):
        self.episode = episode
        self.on_episode = on_episode

    def _cache_size(self) -> int:
        return self.episode.compiles()

    def __call__(self, keys, env_params, victim_params, params: AttackParams):
        b = keys.shape[0]
        if jnp.ndim(params.budget) == 0:
            params = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (b,) + jnp.shape(x)), params)
        rows = []
        for i in range(b):
            p_i = jax.tree.map(lambda x: x[i], params)
            m, _ = self.episode(keys[i], env_params, victim_params, p_i)
            rows.append(m)
            if self.on_episode is not None:
                self.on_episode(i, m)
        return jax.tree.map(lambda *xs: np.stack(xs), *rows), None


@dataclass
class HostStudy(Study):
    """``protocol.Study`` whose episodes run in the Python loop of ``HostEpisode``.

    Everything else (``run``, ``reference``, ``control``, ``tune_and_test``) is ``Study``'s own.
    ``on_episode(i, metrics)`` is called after each episode (progress bars).
    """

    on_episode: Any = None

    def _fn(self, which: str) -> Callable:
        if which not in self._fns:
            sched = {"attack": self.scheduler, "control": MatchedTiming(self.scheduler),
                     "none": NoAttack(self.policy, self.scheduler.horizon)}[which]
            cfg = EpisodeConfig(max_steps=self.max_steps, force=self.force)
            ep = HostEpisode(cfg, self.env, self.policy, sched, self.perturbation)
            self._fns[which] = _HostBatch(ep, self.on_episode)
        return self._fns[which]


def study_class(env: Env, predictor: str = "") -> type[Study]:
    """The study an env's episodes run in: ``Study`` (one jitted ``lax.scan``) for a jittable env,
    ``HostStudy`` (the Python loop) for one that is not (the real Atari games, TORCS), and for CP with
    native MuJoCo forks (``predictor="native"``): its planning runs on the host anyway, and the host
    loop plans only while the budget lasts and stops at the episode's end, where a vmapped scan plans
    at every step of every seed."""
    return HostStudy if predictor == "native" or not getattr(env, "jittable", True) else Study
