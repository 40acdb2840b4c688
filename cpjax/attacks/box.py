"""The observation box a perturbation keeps the victim's observation in.

An env may declare ``obs_low`` / ``obs_high`` (scalars or ``[obs_dim]`` arrays, ``-inf`` / ``inf``
allowed: the driving env's physical ranges, brax's velocity clip for hopper and walker2d); a
perturbed observation outside them would be one the env can never produce.  The perturbations
(``cpjax.attacks.cw``, ``cpjax.attacks.fgsm``) take the box as traced hyper-parameters
(``CWHyper(obs_low=..., obs_high=...)``); ``obs_box`` reads it off an env.
"""

from __future__ import annotations

import jax.numpy as jnp

from cpjax.types import Array, Env


def obs_box(env: Env) -> tuple[Array, Array]:
    """``(low, high)`` float32 bounds of ``env``'s observations: its ``obs_low`` / ``obs_high``, or
    the whole real line ``(-inf, inf)`` for an env that declares none."""
    low, high = getattr(env, "obs_low", None), getattr(env, "obs_high", None)
    if low is None or high is None:
        low, high = -jnp.inf, jnp.inf
    return jnp.asarray(low, jnp.float32), jnp.asarray(high, jnp.float32)
