"""Agents trained with other libraries, as cpjax victims: Stable-Baselines3 and CleanRL (no torch needed).

    from cpjax.agents.importers import load_sb3, load_cleanrl, load_spec
    policy, params, manifest = load_sb3("ppo_pendulum.zip", env, vecnormalize="vecnormalize.pkl")
    policy, params, manifest = load_spec("sb3:ppo_pendulum.zip,vecnormalize.pkl", env)   # the CLI's --victim

Files are read without executing anything in them (:mod:`.torchfile`); a pickle that names any
global outside a small allow-list is refused with ``UnsafeFileError``.
"""

from __future__ import annotations

from pathlib import Path

from cpjax.agents.importers.cleanrl import load_cleanrl
from cpjax.agents.importers.common import ImporterError, file_sha256
from cpjax.agents.importers.policy import ImportedPolicy
from cpjax.agents.importers.sb3 import load_sb3, read_vecnormalize
from cpjax.agents.importers.torchfile import UnsafeFileError

__all__ = ["load_sb3", "load_cleanrl", "load_spec", "is_spec", "spec_files", "spec_digest", "read_vecnormalize",
           "ImportedPolicy", "ImporterError", "UnsafeFileError", "PREFIXES"]

PREFIXES = ("sb3", "cleanrl")


def is_spec(spec: object) -> bool:
    """``sb3:PATH[,VECNORMALIZE]`` or ``cleanrl:PATH[,NORM.npz]``."""
    return isinstance(spec, (str, Path)) and str(spec).partition(":")[0] in PREFIXES and ":" in str(spec)


def spec_files(spec: str) -> tuple[str, Path, Path | None]:
    """``(library, agent file, statistics file or None)`` of a spec; refuses a missing file in one line."""
    lib, _, rest = str(spec).partition(":")
    main, _, extra = rest.partition(",")
    files = [Path(main)] + ([Path(extra)] if extra else [])
    for f in files:
        if not f.is_file():
            raise ImporterError(f"--victim {spec}: {f} does not exist (expected {lib}:AGENT_FILE[,STATS_FILE])")
    return lib, files[0], files[1] if extra else None


def load_spec(spec: str, env):
    """The victim a ``--victim sb3:...`` / ``cleanrl:...`` spec names, for ``env``: ``(policy, params, manifest)``."""
    lib, main, extra = spec_files(spec)
    if lib == "sb3":
        return load_sb3(main, env, vecnormalize=extra)
    return load_cleanrl(main, env, obs_norm=extra)


def spec_digest(spec: str) -> str:
    """sha256 of the spec's files and the spec's library: the run identity of an imported victim."""
    lib, main, extra = spec_files(spec)
    return f"{lib}-{file_sha256(main, extra)}"
