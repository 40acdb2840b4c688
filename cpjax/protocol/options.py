"""Options several verbs share: an env's make-arguments and default horizons, per-task path entries.

Verbs import these from here rather than from each other.
"""

from __future__ import annotations

from cpjax.envs import ATARI, ATARI_JAX, MUJOCO

ANY_ATARI = ATARI + ATARI_JAX


def env_kwargs_of(env: str, points: int) -> dict:
    """``make``'s keyword arguments for ``env`` from the studies' options: ``points`` for Atari only."""
    return {"points": points} if env in ANY_ATARI else {}


def default_horizons(env: str, n: int = 0, m: int = 0) -> tuple[int, int]:
    """``(N, M)``, a 0 replaced by the env's default: the paper's N = M = 2 for Atari, else N = 1, M = 3."""
    n = n or (2 if env in ANY_ATARI else 1)
    return n, m or (n if env in ANY_ATARI else 3)


def overrides(entries: tuple[str, ...], envs: tuple[str, ...], what: str) -> dict[str, str]:
    """``("hopper=/p", ...)`` -> ``{"hopper": "/p"}``; one bare path is allowed with exactly one env."""
    out = {}
    for e in entries:
        env, sep, path = e.partition("=")
        if not sep:
            if len(envs) != 1 or len(entries) != 1:
                raise ValueError(f"--{what} {e!r}: with several envs give ENV=PATH entries")
            env, path = envs[0], e
        if env not in MUJOCO:
            raise ValueError(f"--{what} {e!r}: unknown env {env!r}; allowed: {', '.join(MUJOCO)}")
        out[env] = path
    return out
