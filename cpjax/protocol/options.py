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


def check_controls(controls) -> None:
    """``ValueError`` unless ``controls`` is ``random`` plus any of ``block`` / ``first``."""
    from cpjax.attacks.baselines import CONTROL_TIMINGS

    bad = [c for c in controls if c not in CONTROL_TIMINGS]
    if bad or "random" not in controls or len(set(controls)) != len(controls):
        raise ValueError(f"--controls must hold random and any of block, first, once each; got {' '.join(controls) or '(none)'}")


def check_warmup(env: str, warmup_steps: int) -> None:
    """``ValueError`` for a negative warm-up, or one asked of an env without settled starts."""
    if int(warmup_steps) != warmup_steps or warmup_steps < 0:
        raise ValueError(f"--warmup-steps must be an int >= 0, got {warmup_steps!r}")
    if warmup_steps and env not in ("driving", "driving-discrete"):
        raise ValueError(f"--warmup-steps is for the driving envs (settled starts); {env} has none")


def with_warmup(setup, warmup_steps: int):
    """The attack setup with the driving env's settled start of ``warmup_steps`` (0: unchanged)."""
    if not warmup_steps:
        return setup
    return setup._replace(env_params=setup.env_params.replace(warmup_steps=int(warmup_steps)))
