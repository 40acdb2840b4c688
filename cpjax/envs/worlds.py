"""Worlds by name: any gymnax or Brax env, a Gymnasium env whose state restores exactly, or a user's own
jittable env, as a cpjax ``Env``.

``make("gymnax:CartPole-v1")``, ``make("brax:ant")``, ``make("gymnasium:Hopper-v4")`` (``cpjax.envs.gymnasium_env``:
Gymnasium's own env on the host, forked by restoring a snapshot of its state) and ``make("mypkg.envs:make_env")`` (a function
``make_env(**kwargs)`` returning a cpjax ``Env``, a gymnax ``Environment`` or ``(env, params)``, or a Brax
env) all give a pure, unbatched, jittable env behind ``cpjax.types.Env``, wrapped in
``cpjax.envs.wrappers.TrackReturn`` so that its state carries the reward accumulated since reset, which
the default divergence of such a world reads (``cpjax.divergences.return_drop``).  The adapters
(``cpjax.envs.gymnax_env``, ``cpjax.envs.brax_env``) share the conventions below:

* observations are flattened to float32 ``[obs_dim]``; ``observe(state)`` is the observation the state
  was reached with (kept in the state, so a fork carries it);
* actions: a discrete space is ``DiscreteSpace(n)``; a box is ``BoxSpace(act_dim, low, high)`` when its
  bounds are one number each, and refused (one line) when they differ per dimension;
* ``info["crashed"]`` is the library's own termination flag, ``info["truncated"]`` the step limit
  ``params.max_steps`` reached without it, ``done = crashed | truncated``; there is no auto-reset.

``list_worlds()`` names every world the installed libraries register.  A name they do not know, or
a missing optional package (gymnax: ``pip install 'cpjax[gymnax]'``), is one ``ValueError`` naming the
value and what is allowed.
"""

from __future__ import annotations

import re
import sys
from typing import Any

import flax.struct
import numpy as np

from cpjax.factories import call_factory, import_factory, module_tree
from cpjax.types import Array, BoxSpace, DiscreteSpace

__all__ = ["FACTORY_SPEC", "FAMILIES", "WorldParams", "check_world", "is_world", "list_worlds",
           "make_world", "space_of", "world_digest"]

FAMILIES = ("gymnax", "brax", "gymnasium")  # name prefixes: "gymnax:CartPole-v1", "brax:ant", "gymnasium:Hopper-v4"
FACTORY_SPEC = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")  # module:function


@flax.struct.dataclass
class WorldParams:
    """Traced parameters of an adapted world.

    Attributes:
      env: the library's own parameters (gymnax ``EnvParams``; ``None`` for Brax).
      max_steps: episode length; the step that reaches it is ``truncated``.
    """

    env: Any
    max_steps: int = 1000


def is_world(name: Any) -> bool:
    """Whether ``name`` names a world of this module: ``gymnax:ID``, ``brax:NAME``, ``gymnasium:ID`` or
    ``module:factory``."""
    if not isinstance(name, str) or ":" not in name:
        return False
    return name.partition(":")[0] in FAMILIES or bool(FACTORY_SPEC.match(name))


def _names(family: str) -> tuple[str, ...]:
    """The env names ``family`` registers. Raises ValueError when its package is not installed."""
    try:
        if family == "gymnax":
            import gymnax

            return tuple(gymnax.registered_envs)
        if family == "gymnasium":
            from cpjax.envs.gymnasium_env import registered

            return registered()
        from brax import envs

        return tuple(envs._envs)  # pylint: disable=protected-access  (brax has no public listing)
    except ImportError:
        raise ValueError(f"{family} worlds need the optional package {family}: "
                         f"pip install 'cpjax[{family}]'") from None


def list_worlds() -> tuple[str, ...]:
    """Every ``gymnax:ID``, ``brax:NAME`` and ``gymnasium:ID`` the installed libraries register (a missing one
    lists nothing; a Gymnasium id is listed whether or not cpjax can fork it)."""
    out: list[str] = []
    for family in FAMILIES:
        try:
            out += [f"{family}:{n}" for n in _names(family)]
        except ValueError:
            pass
    return tuple(out)


def check_world(name: str) -> None:
    """Refuse, in one line, a world name its library does not register or a factory that cannot be imported.

    Raises:
      ValueError: naming the value and what is allowed.
    """
    family, _, rest = name.partition(":")
    if family in FAMILIES:
        names = _names(family)
        if rest not in names:
            import difflib

            close = difflib.get_close_matches(rest, names, n=3)
            listed = ", ".join(names[:40]) + (f", ... ({len(names)} in all: cpjax.envs.worlds.list_worlds())"
                                              if len(names) > 40 else "")
            raise ValueError(f"unknown {family} env {rest!r} in {name!r}"
                             + (f" (did you mean {', '.join(close)}?)" if close else "") + f"; allowed: {listed}")
        return
    import_factory(name, "--env")


def world_digest(spec: str) -> str:
    """What a run's identity records of a world or a factory (``--env``, ``--divergence``): the library and
    its version for ``gymnax:ID`` / ``brax:NAME``, a hash of the module's source for ``module:factory``, so
    a changed world never resumes a run made in the old one."""
    import hashlib
    from importlib.metadata import version

    family = spec.partition(":")[0]
    if family == "gymnasium":  # the physics or the emulator is another package's
        return ", ".join(f"{p} {version(p)}" for p in ("gymnasium", "mujoco", "ale-py"))
    if family in FAMILIES:
        return f"{family} {version(family)}"
    module, _ = import_factory(spec, "--env")
    h = hashlib.sha256(spec.encode())
    for name, source in module_tree(module):  # the factory's module and every module of its tree it imports
        h.update(f"\0{name}\0".encode() + source)
    return h.hexdigest()[:16]


def make_world(name: str, **kwargs: Any):
    """Build the world ``name`` names (see the module docstring), wrapped in ``TrackReturn``.

    Args:
      name: ``gymnax:ID``, ``brax:NAME``, ``gymnasium:ID`` or ``module:factory``.
      **kwargs: to ``gymnax.make``, to the Brax env's constructor (e.g. ``backend="spring"``), to
        ``gymnasium.make``, or to the factory.
    Raises:
      ValueError: an unknown name, a missing package, a factory that returns no env, or an action box
        with per-dimension bounds.
    """
    from cpjax.envs.wrappers import TrackReturn
    from cpjax.types import Env

    check_world(name)
    family, _, rest = name.partition(":")
    if family == "gymnax":
        from cpjax.envs.gymnax_env import GymnaxWorld

        return TrackReturn(GymnaxWorld(rest, **kwargs))
    if family == "brax":
        from cpjax.envs.brax_env import BraxWorld

        return TrackReturn(BraxWorld(rest, **kwargs))
    if family == "gymnasium":
        from cpjax.envs.gymnasium_env import GymnasiumWorld

        return TrackReturn(GymnasiumWorld(rest, **kwargs))
    made = call_factory(name, "factory(**kwargs) -> a cpjax Env, a gymnax env or (env, params), or a Brax env",
                        None, flag="--env", **kwargs)
    env, params = made if isinstance(made, tuple) and len(made) == 2 else (made, None)
    if _is_gymnax(env):
        from cpjax.envs.gymnax_env import GymnaxWorld

        return TrackReturn(GymnaxWorld(env, params=params, name=name))
    if _is_brax(env):
        from cpjax.envs.brax_env import BraxWorld

        return TrackReturn(BraxWorld(env, name=name))
    if isinstance(env, Env):
        return TrackReturn(env)
    raise ValueError(f"--env {name}: the factory returned a {type(env).__name__}; expected a cpjax Env "
                     "(cpjax.types.Env), a gymnax Environment (or (env, params)) or a Brax env")


def _is_gymnax(env: Any) -> bool:
    # an instance of gymnax's class means gymnax is imported: a factory of another world never pays
    # for importing gymnax (seconds) just to be told it is not one
    module = sys.modules.get("gymnax.environments.environment")
    return module is not None and isinstance(env, module.Environment)


def _is_brax(env: Any) -> bool:
    module = sys.modules.get("brax.envs.base")  # likewise
    return module is not None and isinstance(env, module.Env)


def space_of(space: Any, name: str) -> BoxSpace | DiscreteSpace:
    """cpjax's action space for a library's (``n`` for discrete; ``low``/``high``/``shape`` for a box).

    Raises:
      ValueError: a box whose bounds differ per dimension (cpjax's ``BoxSpace`` has one low and one
        high), or one that is not a vector.
    """
    if hasattr(space, "n"):
        return DiscreteSpace(int(space.n))
    shape = tuple(int(s) for s in space.shape)
    low, high = np.broadcast_to(np.asarray(space.low, np.float32), shape), np.broadcast_to(
        np.asarray(space.high, np.float32), shape)
    if len(shape) != 1:
        raise ValueError(f"env {name!r}: action box of shape {shape}; cpjax takes a vector [act_dim]")
    if low.size and (np.ptp(low) > 0 or np.ptp(high) > 0):
        raise ValueError(f"env {name!r}: action bounds differ per dimension (low={low.tolist()}, "
                         f"high={high.tolist()}); cpjax's BoxSpace has one low and one high")
    return BoxSpace(shape[0], float(low.flat[0]), float(high.flat[0]))


def strong(tree: Any, like: Any = None) -> Any:
    """Every leaf a (not weakly typed) array, of ``like``'s dtypes when given: a ``lax.scan`` carry then
    keeps its type from reset to step (libraries leave Python numbers in their states)."""
    import jax
    import jax.numpy as jnp

    if like is None:
        return jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.asarray(x).dtype), tree)
    return jax.tree.map(lambda x, old: jnp.asarray(x, dtype=old.dtype), tree, like)


def flat(obs: Any) -> Array:
    """An observation as cpjax takes it: float32 ``[obs_dim]``."""
    import jax.numpy as jnp

    return jnp.ravel(jnp.asarray(obs)).astype(jnp.float32)
