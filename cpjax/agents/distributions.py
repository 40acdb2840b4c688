"""Small action distributions usable inside ``jit``/``vmap``/``grad``.

Every distribution is a ``flax.struct.dataclass`` (a pytree, so networks can return it) with

* ``sample(key) -> raw``: a *raw* sample (pre-squash for a Gaussian);
* ``log_prob(raw) -> [...]``: log-density of a raw sample, summed over the event;
* ``entropy() -> [...]``: closed-form entropy of the raw distribution;
* ``mode() -> raw``: the deterministic raw action (argmax / mean / ``logit > 0``);
* ``postprocess(raw) -> action``: the action the environment receives (tanh into the box,
  clipping, or identity).

Learners store raw samples and never look inside.  PPO only needs ratios of densities: for any
bijective ``postprocess`` the Jacobian is the same under the old and the new policy and cancels,
so ``log_prob`` of the raw sample is exactly what the clipped surrogate needs (and
:meth:`DiagGaussian.log_det_jacobian` is there when a density of the squashed action is wanted).

Shapes broadcast over any leading batch axes: ``Categorical(logits [..., n])`` has a scalar event,
``DiagGaussian(mean [..., d])`` an event ``[d]``, ``Bernoulli(logit [...])`` a scalar event.  A
``Joint`` of several is a product distribution whose samples are tuples; that is how the
antagonist's head ``(attack? ~ Bernoulli, target a' ~ Gaussian or Categorical)`` plugs into PPO.
"""

from __future__ import annotations

import math
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

from cpjax.types import Array, PRNGKey

__all__ = ["Categorical", "DiagGaussian", "Bernoulli", "Joint", "Distribution"]

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
SQUASH_MODES = ("none", "tanh", "clip")


@flax.struct.dataclass
class Categorical:
    """Categorical over ``n`` classes; samples are int32 indices ``[...]``."""

    logits: Array  # [..., n]

    def sample(self, key: PRNGKey) -> Array:
        return jax.random.categorical(key, self.logits, axis=-1).astype(jnp.int32)

    def log_prob(self, x: Array) -> Array:
        logp = jax.nn.log_softmax(self.logits, axis=-1)
        idx = jnp.asarray(x, jnp.int32)[..., None]
        return jnp.take_along_axis(logp, idx, axis=-1)[..., 0]

    def entropy(self) -> Array:
        logp = jax.nn.log_softmax(self.logits, axis=-1)
        return -jnp.sum(jnp.exp(logp) * logp, axis=-1)

    def mode(self) -> Array:
        return jnp.argmax(self.logits, axis=-1).astype(jnp.int32)

    def postprocess(self, x: Array) -> Array:
        return x


@flax.struct.dataclass
class DiagGaussian:
    """Diagonal Gaussian over raw ``u [..., d]``, optionally squashed into ``[low, high]``.

    ``squash="tanh"`` maps ``u -> mid + half * tanh(u)`` (the convention of
    ``cpjax.agents.networks.NetworkPolicy``); ``"clip"`` clips ``u`` to the box; ``"none"`` leaves
    it.  ``log_prob``/``entropy`` are those of the raw Gaussian.
    """

    mean: Array  # [..., d]
    log_std: Array  # broadcastable to mean
    squash: str = flax.struct.field(pytree_node=False, default="none")
    low: float = flax.struct.field(pytree_node=False, default=-1.0)
    high: float = flax.struct.field(pytree_node=False, default=1.0)

    def sample(self, key: PRNGKey) -> Array:
        std = jnp.exp(self.log_std)
        return self.mean + std * jax.random.normal(key, jnp.shape(self.mean), self.mean.dtype)

    def log_prob(self, u: Array) -> Array:
        log_std = jnp.broadcast_to(self.log_std, jnp.shape(self.mean))
        z = (u - self.mean) * jnp.exp(-log_std)
        return jnp.sum(-0.5 * z**2 - log_std - _HALF_LOG_2PI, axis=-1)

    def entropy(self) -> Array:
        log_std = jnp.broadcast_to(self.log_std, jnp.shape(self.mean))
        return jnp.sum(log_std + 0.5 + _HALF_LOG_2PI, axis=-1)

    def mode(self) -> Array:
        return self.mean

    def postprocess(self, u: Array) -> Array:
        if self.squash == "tanh":
            mid, half = 0.5 * (self.high + self.low), 0.5 * (self.high - self.low)
            return mid + half * jnp.tanh(u)
        if self.squash == "clip":
            return jnp.clip(u, self.low, self.high)
        return u

    def log_det_jacobian(self, u: Array) -> Array:
        """``sum log |d postprocess / du|`` (0 unless tanh): ``log p(action) = log_prob - this``."""
        if self.squash != "tanh":
            return jnp.zeros(jnp.shape(u)[:-1])
        half = 0.5 * (self.high - self.low)
        # log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), numerically stable
        log1m_tanh2 = 2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u))
        return jnp.sum(math.log(half) + log1m_tanh2, axis=-1)


@flax.struct.dataclass
class Bernoulli:
    """Bernoulli with ``P(1) = sigmoid(logit)``; samples are bools ``[...]``."""

    logit: Array  # [...]

    def sample(self, key: PRNGKey) -> Array:
        return jax.random.bernoulli(key, jax.nn.sigmoid(self.logit))

    def log_prob(self, x: Array) -> Array:
        x = jnp.asarray(x, self.logit.dtype)
        return x * jax.nn.log_sigmoid(self.logit) + (1.0 - x) * jax.nn.log_sigmoid(-self.logit)

    def entropy(self) -> Array:
        p = jax.nn.sigmoid(self.logit)
        return -(p * jax.nn.log_sigmoid(self.logit) + (1.0 - p) * jax.nn.log_sigmoid(-self.logit))

    def mode(self) -> Array:
        return self.logit > 0

    def postprocess(self, x: Array) -> Array:
        return x

    @property
    def prob(self) -> Array:
        return jax.nn.sigmoid(self.logit)


@flax.struct.dataclass
class Joint:
    """Product of independent distributions; samples, modes and actions are tuples."""

    parts: tuple  # of distributions

    def sample(self, key: PRNGKey) -> tuple:
        keys = jax.random.split(key, len(self.parts))
        return tuple(d.sample(k) for d, k in zip(self.parts, keys))

    def log_prob(self, xs: tuple) -> Array:
        return sum(d.log_prob(x) for d, x in zip(self.parts, xs, strict=True))

    def entropy(self) -> Array:
        return sum(d.entropy() for d in self.parts)

    def mode(self) -> tuple:
        return tuple(d.mode() for d in self.parts)

    def postprocess(self, xs: tuple) -> tuple:
        return tuple(d.postprocess(x) for d, x in zip(self.parts, xs, strict=True))


Distribution = Categorical | DiagGaussian | Bernoulli | Joint | Any
