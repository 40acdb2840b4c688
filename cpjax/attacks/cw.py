"""Targeted Carlini-Wagner L2 attack on a victim's policy network (the paper's "how-to-attack").

Sun et al. (AAAI 2020, "Adding Perturbation") find, at each critical step, a perturbation
``dx`` such that the victim's policy takes the adversary's target action on ``obs + dx``,
using the C&W technique (Carlini & Wagner, 2017).  This module implements it for ONE observation
and ONE target; batch it with ``jax.vmap`` at the edge::

    attack = CarliniWagner(policy)                      # static: policy, CWConfig
    hyper = CWHyper(obs_low=env_low, obs_high=env_high)  # traced: c, lr, kappa, tol, eps, box
    res = jax.jit(jax.vmap(attack, in_axes=(None, 0, 0, None)))(params, obs_b, targets_b, hyper)

The attack minimises ``||dx||_2^2 + c * f(obs + dx)`` with Adam (an optax loop of
``CWConfig.steps`` steps), projecting ``dx`` after every step onto the feasible box

    max(obs_low - obs, -eps) <= dx <= min(obs_high - obs, eps)

with ``optax.projections.projection_box`` (the observation box intersected with the optional
L-inf cap, itself a box, so the projection is exact).  A projection rather than C&W's tanh change
of variables is used because RL observation boxes are often (partly) infinite.  An outer binary
search over ``c`` of ``CWConfig.search_steps`` steps (``lax.scan``) follows C&W: bisect the
bracket after each round, multiplying ``c`` by 10 while no round has succeeded (a round succeeds
when an iterate of its second half does).  Each round starts from the best success so far (or
where the previous round ended); ``CWConfig.warm_start=False`` restores C&W's restart from zero.
The smallest-L2 successful iterate seen over the whole search is returned; every iterate is
checked, so the result is never worse than the first success found.

``f`` is:

* discrete policies (``policy.output`` = logits ``Z``): the C&W margin
  ``f = max(max_{i != t} Z_i - Z_t, -kappa)``; success means ``argmax Z(obs + dx) == t``.
* continuous policies (``policy.output`` = the squashed action ``pi``): a squared hinge inside
  the tolerance band, ``f = sum_j max(|pi_j - a'_j| - (1 - margin) * tol, 0)^2`` with
  ``margin = CWConfig.band_margin``; success means ``max_j |pi_j - a'_j| <= tol``.  Aiming at a
  band slightly narrower than ``tol`` keeps the iterates near the L2 optimum inside the tolerance.

Numerics: gradients are sanitised (``optax.zero_nans`` then an element-wise cap) before Adam, so
huge ``c``, huge (finite) observations and infinite bounds never produce NaN; the returned
observation is always inside ``[obs_low, obs_high]`` and within ``eps`` of ``obs`` (when ``obs``
itself is in the box).

Tuning and cost: ``lr`` is in observation units; about 0.05 times the typical scale of an
observation coordinate works (normalise observations with very different scales).  The initial
``c`` matters little (Adam is scale-free and the search brackets it).  The default 30 x 6 = 180
Adam steps (one forward and backward pass of the victim each) reach an L2 within about 1-2% of a
2000-step search on small MLP victims, and cost about 5 ms per call on a 2-core CPU for a batch of
64 observations (2x64 tanh MLP, 23-dim observation; about 13 ms for 200).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from cpjax.types import Array, BoxSpace, DiscreteSpace, Params, PerturbationResult, Policy

# Element-wise cap on the gradient before Adam: large enough never to bind in normal use, small
# enough that Adam's second moment (g**2) cannot overflow float32 (3.4e38).
_GRAD_CAP = 1e15
# Cap on the binary-search constant, so that 10 * c never overflows float32.
_C_MAX = 1e30


# ------------------------------------------------------------------------------------ configuration
@flax.struct.dataclass
class CWConfig:
    """Static configuration of the C&W attack (changes the compiled program).

    Attributes:
      steps: Adam steps per value of the constant ``c``.
      search_steps: binary-search steps over ``c``.  Total gradient steps = steps * search_steps.
      band_margin: continuous policies only; the hinge aims at ``(1 - band_margin) * tol``.
      warm_start: start each binary-search round from the best success so far (else from where
        the previous round ended) instead of C&W's restart from ``dx = 0``.  With the short
        rounds used here this reaches a lower L2 and higher success at the same cost.
    """

    steps: int = flax.struct.field(pytree_node=False, default=30)
    search_steps: int = flax.struct.field(pytree_node=False, default=6)
    band_margin: float = flax.struct.field(pytree_node=False, default=0.5)
    warm_start: bool = flax.struct.field(pytree_node=False, default=True)


@flax.struct.dataclass
class CWHyper:
    """Traced hyper-parameters of the C&W attack (sweeping them does not recompile).

    Keep the leaf types of a sweep consistent (all Python floats, or all float32 arrays): JAX
    traces a weakly typed Python float and a float32 array separately.

    Attributes:
      c: the initial constant of the binary search (> 0; with 0 the attack never moves).
      lr: Adam learning rate, in observation units.
      kappa: confidence of the discrete margin loss, in logits (>= 0).
      tol: continuous success tolerance on ``max_j |pi_j(obs + dx) - a'_j|``.
      eps: an optional L-inf cap on ``dx`` (``inf``: none).
      obs_low: scalar or ``[obs_dim]`` lower bound of the observation box (``-inf`` allowed).
      obs_high: scalar or ``[obs_dim]`` upper bound of the observation box (``inf`` allowed).
    """

    c: Array | float = 1.0
    lr: Array | float = 0.05
    kappa: Array | float = 0.0
    tol: Array | float = 0.05
    eps: Array | float = math.inf
    obs_low: Array | float = -math.inf
    obs_high: Array | float = math.inf


# ------------------------------------------------------------------------- shared box utilities
def perturbation_bounds(
    obs: Array, obs_low: Array | float, obs_high: Array | float, eps: Array | float
) -> tuple[Array, Array]:
    """The feasible box of a perturbation: the observation box intersected with the L-inf ball.

    Args:
      obs: [obs_dim] the clean observation.
      obs_low: scalar or [obs_dim] lower bound of the observation box (may be -inf).
      obs_high: scalar or [obs_dim] upper bound of the observation box (may be inf).
      eps: scalar L-inf radius (may be inf).

    Returns:
      (lower, upper), each [obs_dim]: ``max(min(obs_low - obs, 0), -eps)`` and
      ``min(max(obs_high - obs, 0), eps)``.  A clean entry already outside the box (a car sliding
      faster than the box's speedY bound, say) may stay where it is, never be moved by more than
      ``eps``: ``lower <= 0 <= upper`` always.
    """
    lower = jnp.maximum(jnp.minimum(jnp.asarray(obs_low, obs.dtype) - obs, 0.0), -eps)
    upper = jnp.minimum(jnp.maximum(jnp.asarray(obs_high, obs.dtype) - obs, 0.0), eps)
    return lower, upper


def apply_perturbation(
    obs: Array,
    dx: Array,
    obs_low: Array | float,
    obs_high: Array | float,
    eps: Array | float,
) -> Array:
    """``obs + dx``, exactly inside the observation box and within ``eps`` of ``obs``.

    Rounding in ``obs + dx`` can leave the box or the L-inf ball by one ulp; the result is
    clipped into the box (widened to contain ``obs``, as in :func:`perturbation_bounds`) and, where the
    float32 distance to ``obs`` exceeds ``eps``, moved one ulp back towards ``obs``.

    Args:
      obs: [obs_dim] the clean observation.
      dx: [obs_dim] the perturbation (already in ``perturbation_bounds``, up to rounding).
      obs_low, obs_high: scalar or [obs_dim] observation box.
      eps: scalar L-inf radius (may be inf).

    Returns:
      [obs_dim] the perturbed observation.
    """
    low = jnp.minimum(jnp.asarray(obs_low, obs.dtype), obs)  # an entry outside the box may stay
    high = jnp.maximum(jnp.asarray(obs_high, obs.dtype), obs)
    adv = jnp.clip(obs + dx, low, high)
    for _ in range(2):  # one ulp step suffices in practice; a second costs nothing
        adv = jnp.where(jnp.abs(adv - obs) > eps, jnp.nextafter(adv, obs), adv)
    return adv


# ---------------------------------------------------------------------------------- the attack
class _Best(NamedTuple):
    """The best iterates found so far."""

    dx: Array  # [obs_dim] smallest-L2 successful dx
    l2sq: Array  # its squared L2 norm (inf if none)
    found: Array  # bool: some iterate succeeded
    near_dx: Array  # [obs_dim] the iterate closest to success (fallback)
    near_miss: Array  # its misfit (<= 0 means success)


def _best_init(obs: Array) -> _Best:
    zeros = jnp.zeros_like(obs)
    inf = jnp.asarray(jnp.inf, obs.dtype)
    return _Best(zeros, inf, jnp.asarray(False), zeros, inf)


def _best_update(best: _Best, dx: Array, ok: Array, l2sq: Array, miss: Array) -> _Best:
    better = ok & (l2sq < best.l2sq)
    nearer = miss < best.near_miss
    return _Best(
        dx=jnp.where(better, dx, best.dx),
        l2sq=jnp.where(better, l2sq, best.l2sq),
        found=best.found | ok,
        near_dx=jnp.where(nearer, dx, best.near_dx),
        near_miss=jnp.where(nearer, miss, best.near_miss),
    )


@flax.struct.dataclass
class CarliniWagner:
    """Targeted C&W L2 perturbation of one observation; satisfies ``cpjax.types.Perturbation``.

    A frozen dataclass whose fields are static (the policy and the ``CWConfig``): equal
    configurations are equal and hash alike, so it can be a static argument of ``jax.jit`` and
    share one compilation.  See the module docstring for the losses and the search.

    Attributes:
      policy: the victim; ``policy.output`` is attacked (logits or the squashed action).
      cfg: the static configuration.
    """

    policy: Policy = flax.struct.field(pytree_node=False)
    cfg: CWConfig = flax.struct.field(pytree_node=False, default=CWConfig())

    def __post_init__(self):
        space = getattr(self.policy, "action_space", None)
        if not isinstance(space, (BoxSpace, DiscreteSpace)):
            raise TypeError(
                f"CarliniWagner needs a policy with a BoxSpace or DiscreteSpace action_space, got "
                f"{space!r}."
            )
        if isinstance(space, DiscreteSpace) and space.n < 2:
            raise ValueError(f"CarliniWagner needs at least 2 discrete actions, got n={space.n}.")
        for name in ("steps", "search_steps"):
            value = getattr(self.cfg, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"CWConfig.{name} must be an int >= 1, got {value!r}.")
        if not 0.0 <= self.cfg.band_margin < 1.0:
            raise ValueError(f"CWConfig.band_margin must be in [0, 1), got {self.cfg.band_margin!r}.")

    @property
    def discrete(self) -> bool:
        return isinstance(self.policy.action_space, DiscreteSpace)

    # ------------------------------------------------------------------------------ pieces
    def misfit(self, output: Array, target: Array, hyper: CWHyper) -> tuple[Array, Array]:
        """Whether ``output`` reaches ``target``, and by how much it misses.

        Args:
          output: the policy output: [n] logits or [act_dim] action.
          target: scalar int action index or [act_dim] target action.
          hyper: the traced hyper-parameters (``tol`` is used for continuous policies).

        Returns:
          (success bool scalar, miss scalar): the logit margin ``max_{i!=t} Z_i - Z_t`` or
          ``max_j |pi_j - a'_j| - tol``; ``miss <= 0`` iff success (up to argmax ties).
        """
        if self.discrete:
            target = jnp.asarray(target, jnp.int32)
            onehot = jnp.arange(output.shape[-1]) == target
            other = jnp.max(jnp.where(onehot, -jnp.inf, output))
            return jnp.argmax(output) == target, other - output[target]
        err = jnp.max(jnp.abs(output - target))
        return err <= hyper.tol, err - hyper.tol

    def loss(self, output: Array, target: Array, hyper: CWHyper) -> Array:
        """The adversarial term ``f`` (scalar) of the C&W objective; see the module docstring."""
        if self.discrete:
            _, margin = self.misfit(output, target, hyper)
            return jnp.maximum(margin, -hyper.kappa)
        band = (1.0 - self.cfg.band_margin) * hyper.tol
        return jnp.sum(jnp.square(jnp.maximum(jnp.abs(output - target) - band, 0.0)))

    def objective(
        self,
        policy_params: Params,
        obs: Array,
        dx: Array,
        target: Array,
        c: Array,
        hyper: CWHyper,
    ) -> tuple[Array, Array]:
        """The C&W objective ``||dx||^2 + c * f(obs + dx)``.

        Args:
          policy_params: the victim's parameters.
          obs: [obs_dim] the clean observation.
          dx: [obs_dim] the perturbation.
          target: scalar int or [act_dim] target.
          c: scalar constant.
          hyper: the traced hyper-parameters.

        Returns:
          (scalar objective, the policy output at ``obs + dx``).
        """
        out = self.policy.output(policy_params, obs + dx)
        return jnp.sum(jnp.square(dx)) + c * self.loss(out, target, hyper), out

    # ------------------------------------------------------------------------------ the attack
    def __call__(
        self, policy_params: Params, obs: Array, target: Array, hyper: CWHyper = CWHyper()
    ) -> PerturbationResult:
        """Find a small ``dx`` so that the victim outputs ``target`` on ``obs + dx``.

        Args:
          policy_params: the victim's parameters.
          obs: [obs_dim] the clean observation.
          target: scalar int32 action index (discrete) or [act_dim] action (continuous).
          hyper: ``CWHyper`` traced hyper-parameters (constant, step size, tolerance, box).

        Returns:
          ``PerturbationResult(adv_obs [obs_dim], success bool, l2, linf)``.  If no iterate ever
          succeeded, ``adv_obs`` is the iterate that came closest and ``success`` is False.
        """
        obs = jnp.asarray(obs)
        if not jnp.issubdtype(obs.dtype, jnp.floating):
            obs = obs.astype(jnp.float32)
        target = jnp.asarray(target, jnp.int32 if self.discrete else obs.dtype)
        lower, upper = perturbation_bounds(obs, hyper.obs_low, hyper.obs_high, hyper.eps)
        opt = optax.chain(optax.zero_nans(), optax.clip(_GRAD_CAP), optax.adam(hyper.lr))
        grad_fn = jax.value_and_grad(self.objective, argnums=2, has_aux=True)
        # start from the feasible point nearest to obs (0 when obs is inside the box)
        dx0 = optax.projections.projection_box(jnp.zeros_like(obs), lower, upper)

        settle = self.cfg.steps // 2  # iterates before this index do not count for the search

        def inner(carry, i):
            dx, opt_state, c, won, best = carry
            (_, out), g = grad_fn(policy_params, obs, dx, target, c, hyper)
            ok, miss = self.misfit(out, target, hyper)
            best = _best_update(best, dx, ok, jnp.sum(jnp.square(dx)), miss)
            updates, opt_state = opt.update(g, opt_state, dx)
            dx = optax.projections.projection_box(
                optax.apply_updates(dx, updates), lower, upper
            )
            return (dx, opt_state, c, won | (ok & (i >= settle)), best), None

        def outer(carry, _):
            c, lo_c, hi_c, last, best = carry
            if self.cfg.warm_start:  # from the best success so far, else where the last round ended
                start = jnp.where(best.found, best.dx, last)
            else:  # C&W's restart from dx = 0
                start = dx0
            init = (start, opt.init(start), c, jnp.asarray(False), best)
            steps = jnp.arange(self.cfg.steps)
            (last, _, _, won, best), _ = jax.lax.scan(inner, init, steps)
            # C&W binary search: a round that succeeded lowers the upper end of the bracket; a
            # round that failed raises the lower end, or multiplies c by 10 while unbracketed.
            # "Succeeded" counts the second half of the round only, once the iterate has settled
            # for this c (a warm start is itself a success and would always count).
            hi_c = jnp.where(won, jnp.minimum(hi_c, c), hi_c)
            lo_c = jnp.where(won, lo_c, jnp.maximum(lo_c, c))
            c = jnp.where(jnp.isfinite(hi_c), 0.5 * (lo_c + hi_c), jnp.minimum(10.0 * c, _C_MAX))
            return (c, lo_c, hi_c, last, best), None

        c0 = jnp.asarray(hyper.c, obs.dtype)
        init = (c0, jnp.zeros_like(c0), jnp.full_like(c0, jnp.inf), dx0, _best_init(obs))
        (*_, best), _ = jax.lax.scan(outer, init, None, length=self.cfg.search_steps)

        dx = jnp.where(best.found, best.dx, best.near_dx)
        adv = apply_perturbation(obs, dx, hyper.obs_low, hyper.obs_high, hyper.eps)
        ok, _ = self.misfit(self.policy.output(policy_params, adv), target, hyper)
        d = adv - obs
        return PerturbationResult(
            adv_obs=adv,
            success=ok,
            l2=jnp.sqrt(jnp.sum(jnp.square(d))),
            linf=jnp.max(jnp.abs(d)),
        )
