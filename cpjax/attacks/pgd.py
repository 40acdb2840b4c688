"""Every-step L-inf attacks in the victim's normalised-observation space: random, FGSM, PGD, MAD, critic.

The MuJoCo robustness literature (SA-PPO, ATLA, PA-AD) bounds the perturbation of the victim's
*normalised* observation ``(obs - mean) / std`` by ``||.||_inf <= eps``; on the raw observation that
is the per-entry box ``|delta_i| <= eps * scale_i`` with ``scale = std`` (ones for a victim that does
not normalise), intersected here with the observation box ``[obs_low, obs_high]``
(``cpjax.attacks.cw.perturbation_bounds`` / ``apply_perturbation``, which take the per-entry radius
``eps * scale``).  Every attack below returns an observation exactly inside that box; ``eps = 0``
returns ``obs`` itself.  Each is a ``cpjax.types.Perturbation`` for ONE observation (vmap at the
edge), run by the jitted episode driver with an every-step scheduler (``baselines.EveryStep``); ``eps``
and everything else in ``EpsHyper`` are traced, so an ε sweep compiles once.

* ``UniformNoise``: ``dx`` uniform in the box.
* ``PGD`` (static ``PGDConfig``): ``steps`` signed-gradient steps of ``step * eps * scale`` on an
  objective, each projected back onto the box, from ``dx = 0`` or a uniform random start; the
  best iterate seen (the start included) is returned.  ``fgsm()`` is its one full step from 0
  (Goodfellow et al.'s FGSM in normalised space), ``mad()`` is Zhang et al. (2020)'s maximal action
  difference.  Objectives, to be made *worse for the victim*:

  - ``"target"``: the victim's output toward the scheduler's target action ``a'``: minimise
    ``||pi(obs + dx) - a'||^2`` (discrete: the cross-entropy of ``a'``).  Success:
    ``max_j |pi_j - a'_j| <= tol`` (discrete: ``argmax == a'``).
  - ``"deviation"`` (MAD): away from the clean action: maximise ``||pi(obs + dx) - pi(obs)||^2``
    (for a Gaussian policy of fixed std, the KL of SA-PPO's MAD up to a constant; discrete: the
    cross-entropy of the clean greedy action).  Its gradient vanishes at ``dx = 0``: use a random
    start.  ``target`` is ignored.  Success: ``max_j |pi_j - pi_j(obs)| > tol`` (discrete: the greedy
    action changed).
  - ``"critic"``: minimise a critic's ``Q(obs, pi(obs + dx))`` (Pattanaik et al. 2018; SA-PPO's
    "critic" attack).  ``critic(critic_params, obs, action) -> scalar`` is static, its parameters
    are ``EpsHyper.critic``.  ``target`` is ignored; success: Q dropped below its clean value.

The L2 variant (``norm="l2"`` in ``PGDConfig`` and ``UniformNoise``): the ball
``||delta / scale||_2 <= eps`` (the same normalised coordinates), intersected with the observation
box; a PGD step moves ``step * eps`` along the normalised gradient (the steepest step of an L2 ball),
the random start and the noise are uniform in the ball, FGSM's one step is the fast gradient method
(FGM) of Goodfellow et al.'s L2 form.

Randomness: the ``Perturbation`` protocol passes no key, so a random draw is keyed by
``EpsHyper.seed`` folded with a hash of the observation's bits (``obs_key``): the same observation
gets the same noise (which lets the ε-bounded Critical Point attack recompute exactly the
perturbation it planned with), successive observations of an episode get different noise.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.attacks.cw import apply_perturbation, perturbation_bounds
from cpjax.types import Array, BoxSpace, DiscreteSpace, Params, PerturbationResult, Policy, PRNGKey, PyTree

OBJECTIVES = ("target", "deviation", "critic")
NORMS = ("linf", "l2")


# ------------------------------------------------------------------------------------- the budget
@flax.struct.dataclass
class EpsHyper:
    """Traced hyper-parameters of the ε-box attacks (sweeping them does not recompile).

    Attributes:
      eps: L-inf radius in normalised units (>= 0): ``|delta_i| <= eps * scale_i``.
      scale: ``[obs_dim]`` (or scalar) per-entry scale, the victim's observation std (> 0).
      step: PGD step size as a fraction of the radius (FGSM: 1).
      tol: continuous policies: the action distance that counts as reached / changed.
      obs_low, obs_high: scalar or ``[obs_dim]`` observation box (``-inf`` / ``inf`` allowed).
      seed: uint32, folded with the observation's hash for random draws (``obs_key``).
      critic: the critic's parameters (``"critic"`` objective only).
    """

    eps: Array | float = 0.0
    scale: Array | float = 1.0
    step: Array | float = 0.25
    tol: Array | float = 0.05
    obs_low: Array | float = -math.inf
    obs_high: Array | float = math.inf
    seed: Array | int = 0
    critic: PyTree = None

    @staticmethod
    def create(eps: float, scale=1.0, step: float = 0.25, tol: float = 0.05, obs_low=-math.inf,
               obs_high=math.inf, seed: int = 0, critic: PyTree = None) -> "EpsHyper":
        """An ``EpsHyper`` of float32 / uint32 arrays from concrete values, checked here (not inside jit).

        Raises:
          ValueError: ``eps`` not a finite number >= 0, ``scale`` not finite and > 0, ``step`` not > 0.
        """
        validate_eps(eps)
        s = np.asarray(scale, np.float64)
        if s.size == 0 or not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise ValueError(f"the ε scale (the victim's observation std) must be finite and > 0, got {scale!r}")
        if not (np.isfinite(step) and step > 0):
            raise ValueError(f"the PGD step (a fraction of ε) must be > 0, got {step!r}")
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        return EpsHyper(eps=f32(eps), scale=f32(scale), step=f32(step), tol=f32(tol), obs_low=f32(obs_low),
                        obs_high=f32(obs_high), seed=jnp.asarray(seed, jnp.uint32), critic=critic)


def victim_obs_scale(victim_params: PyTree, obs_dim: int) -> np.ndarray:
    """The unit of ε: the victim's observation std (``victim_params["obs_norm"]["std"]``, as
    ``cpjax.zoo.load_victim`` returns a normalising victim), or ones for one that does not normalise."""
    norm = victim_params.get("obs_norm") if isinstance(victim_params, dict) else None
    return np.asarray(norm["std"], np.float32) if norm is not None else np.ones(obs_dim, np.float32)


def validate_eps(eps) -> None:
    """ε must be a finite number >= 0 (checked at the boundary, never inside jit).

    Raises:
      ValueError: naming the value.
    """
    e = np.asarray(eps, np.float64)
    if e.ndim or not np.isfinite(e) or e < 0:
        raise ValueError(f"ε (eps) must be a finite number >= 0, got {eps!r}")


def eps_bounds(obs: Array, hyper: EpsHyper) -> tuple[Array, Array]:
    """``(lower, upper)`` ``[obs_dim]``: the feasible perturbations, ``|delta_i| <= eps * scale_i``
    intersected with the observation box (``perturbation_bounds``)."""
    return perturbation_bounds(obs, hyper.obs_low, hyper.obs_high, radius(obs, hyper))


def radius(obs: Array, hyper: EpsHyper) -> Array:
    """``[obs_dim]`` per-entry L-inf radius ``eps * scale`` in raw observation units."""
    return jnp.broadcast_to(jnp.asarray(hyper.eps, obs.dtype) * jnp.asarray(hyper.scale, obs.dtype), obs.shape)


def project(obs: Array, dx: Array, hyper: EpsHyper, norm: str = "linf") -> Array:
    """``obs + dx`` moved exactly into the ε-ball of ``norm`` and the observation box: ``[obs_dim]``."""
    dx = feasible(obs, dx, hyper, norm)
    return apply_perturbation(obs, dx, hyper.obs_low, hyper.obs_high,
                              radius(obs, hyper) if norm == "linf" else jnp.inf)


def _check_norm(norm: str, who: str) -> None:
    if norm not in NORMS:
        raise ValueError(f"{who}: unknown norm {norm!r}; allowed: {', '.join(NORMS)}")


def feasible(obs: Array, dx: Array, hyper: EpsHyper, norm: str = "linf") -> Array:
    """``dx`` moved into the ε-ball of ``norm`` (in normalised units) and the observation box: ``[obs_dim]``.

    L-inf: clipped into ``eps_bounds``.  L2: scaled back onto the ball ``||dx / scale||_2 <= eps``, then
    clipped into the box (which contains ``dx = 0``, so the clip only shortens it).
    """
    dx = jnp.nan_to_num(dx)
    if norm == "linf":
        lower, upper = eps_bounds(obs, hyper)
        return jnp.clip(dx, lower, upper)
    s = jnp.broadcast_to(jnp.asarray(hyper.scale, obs.dtype), obs.shape)
    u = dx / s
    n = jnp.sqrt(jnp.sum(jnp.square(u)))
    u = u * jnp.minimum(1.0, jnp.asarray(hyper.eps, obs.dtype) / jnp.maximum(n, jnp.finfo(obs.dtype).tiny))
    lower, upper = perturbation_bounds(obs, hyper.obs_low, hyper.obs_high, jnp.inf)
    return jnp.clip(u * s, lower, upper)


def steepest_step(g: Array, obs: Array, hyper: EpsHyper, norm: str = "linf") -> Array:
    """The step of size ``step * eps`` (normalised units) along which ``g`` rises fastest under ``norm``."""
    g = jnp.nan_to_num(g)
    if norm == "linf":
        return jnp.asarray(hyper.step, obs.dtype) * radius(obs, hyper) * jnp.sign(g)
    s = jnp.broadcast_to(jnp.asarray(hyper.scale, obs.dtype), obs.shape)
    gu = g * s  # the gradient in normalised coordinates
    n = jnp.sqrt(jnp.sum(jnp.square(gu)))
    size = jnp.asarray(hyper.step, obs.dtype) * jnp.asarray(hyper.eps, obs.dtype)
    return size * s * gu / jnp.maximum(n, jnp.finfo(obs.dtype).tiny)


def random_point(key: PRNGKey, obs: Array, hyper: EpsHyper, norm: str = "linf") -> Array:
    """``dx`` uniform in the feasible set of ``norm`` (L2: uniform in the ball, then the box's clip)."""
    if norm == "linf":
        lower, upper = eps_bounds(obs, hyper)
        return lower + jax.random.uniform(key, obs.shape, obs.dtype) * (upper - lower)
    k_dir, k_r = jax.random.split(key)
    z = jax.random.normal(k_dir, obs.shape, obs.dtype)
    z = z / jnp.maximum(jnp.sqrt(jnp.sum(jnp.square(z))), jnp.finfo(obs.dtype).tiny)
    r = jnp.asarray(hyper.eps, obs.dtype) * jax.random.uniform(k_r, (), obs.dtype) ** (1.0 / obs.shape[-1])
    return feasible(obs, r * z * jnp.asarray(hyper.scale, obs.dtype), hyper, norm)


def normalised_l2(obs: Array, adv_obs: Array, scale: Array | float) -> Array:
    """``||(adv - obs) / scale||_2``: the perturbation's size in the units of an L2 ε (scalar)."""
    return jnp.sqrt(jnp.sum(jnp.square((adv_obs - obs) / jnp.asarray(scale, obs.dtype))))


def normalised_linf(obs: Array, adv_obs: Array, scale: Array | float) -> Array:
    """``max_i |adv_i - obs_i| / scale_i``: the perturbation's size in the units of ε (scalar)."""
    return jnp.max(jnp.abs(adv_obs - obs) / jnp.asarray(scale, obs.dtype))


def obs_key(seed: Array, obs: Array) -> PRNGKey:
    """A PRNG key from ``seed`` and the bits of ``obs`` (an FNV-style hash): a new key per observation."""
    bits = jax.lax.bitcast_convert_type(obs.astype(jnp.float32), jnp.uint32)
    mult = jnp.uint32(2654435761) * (jnp.arange(bits.shape[-1], dtype=jnp.uint32) * jnp.uint32(2) + jnp.uint32(1))
    h = jnp.sum(bits * mult, dtype=jnp.uint32) ^ jnp.uint32(2166136261)
    return jax.random.fold_in(jax.random.key(jnp.asarray(seed, jnp.uint32)), h)


def _result(obs: Array, adv: Array, success: Array) -> PerturbationResult:
    d = adv - obs
    return PerturbationResult(adv, success, jnp.sqrt(jnp.sum(jnp.square(d))), jnp.max(jnp.abs(d), initial=0.0))


def _float_obs(obs: Array) -> Array:
    obs = jnp.asarray(obs)
    return obs if jnp.issubdtype(obs.dtype, jnp.floating) else obs.astype(jnp.float32)


def _check_policy(policy: Policy, who: str) -> None:
    space = getattr(policy, "action_space", None)
    if not isinstance(space, (BoxSpace, DiscreteSpace)):
        raise TypeError(f"{who} needs a policy with a BoxSpace or DiscreteSpace action_space, got {space!r}.")


# --------------------------------------------------------------------------------------- random
@flax.struct.dataclass
class UniformNoise:
    """``dx`` uniform in the ε-box (the literature's "random" attack), or in the L2 ball
    (``norm="l2"``); a ``Perturbation``.

    ``target`` is ignored; ``success`` is whether the victim's action moved by more than ``tol``
    (discrete: changed).  Frozen and hashable (the policy is a static field).
    """

    policy: Any = flax.struct.field(pytree_node=False)
    norm: str = flax.struct.field(pytree_node=False, default="linf")

    def __post_init__(self):
        _check_policy(self.policy, "UniformNoise")
        _check_norm(self.norm, "UniformNoise")

    def __call__(self, policy_params: Params, obs: Array, target: Array, hyper: EpsHyper) -> PerturbationResult:
        """Args: obs ``[obs_dim]``; target unused.  Returns ``PerturbationResult``."""
        del target
        obs = _float_obs(obs)
        adv = project(obs, random_point(obs_key(hyper.seed, obs), obs, hyper, self.norm), hyper, self.norm)
        return _result(obs, adv, _moved(self.policy, policy_params, obs, adv, hyper.tol))


def _moved(policy: Policy, params: Params, obs: Array, adv: Array, tol: Array) -> Array:
    a, b = policy.output(params, obs), policy.output(params, adv)
    if isinstance(policy.action_space, DiscreteSpace):
        return jnp.argmax(a) != jnp.argmax(b)
    return jnp.max(jnp.abs(a - b)) > tol


# ------------------------------------------------------------------------------------------ PGD
@flax.struct.dataclass
class PGDConfig:
    """Static configuration of ``PGD`` (changing it recompiles).

    Attributes:
      steps: signed-gradient steps (>= 1).
      objective: ``"target"``, ``"deviation"`` or ``"critic"`` (``OBJECTIVES``; module docstring).
      random_start: start from a uniform draw in the box (else from ``dx = 0``).
      norm: ``"linf"`` (the ε-box) or ``"l2"`` (the L2 ball of radius ε, normalised units).
    """

    steps: int = flax.struct.field(pytree_node=False, default=10)
    objective: str = flax.struct.field(pytree_node=False, default="target")
    random_start: bool = flax.struct.field(pytree_node=False, default=True)
    norm: str = flax.struct.field(pytree_node=False, default="linf")


@flax.struct.dataclass
class PGD:
    """Projected signed-gradient descent in the ε-box; satisfies ``cpjax.types.Perturbation``.

    Each step moves every entry by ``step * eps * scale_i`` along the sign of the gradient (the
    steepest step of an L-inf ball in normalised coordinates), then clips into the box.  Frozen and
    hashable (every field is static).

    Attributes:
      policy: the victim; ``policy.output`` is attacked.
      cfg: ``PGDConfig``.
      critic: ``critic(critic_params, obs, action) -> Q`` for the ``"critic"`` objective, else None.
    """

    policy: Any = flax.struct.field(pytree_node=False)
    cfg: PGDConfig = flax.struct.field(pytree_node=False, default=PGDConfig())
    critic: Callable | None = flax.struct.field(pytree_node=False, default=None)

    def __post_init__(self):
        _check_policy(self.policy, "PGD")
        cfg = self.cfg
        if not (isinstance(cfg.steps, int) and cfg.steps >= 1):
            raise ValueError(f"PGDConfig.steps must be an int >= 1, got {cfg.steps!r}")
        _check_norm(cfg.norm, "PGDConfig")
        if cfg.objective not in OBJECTIVES:
            raise ValueError(f"unknown PGD objective {cfg.objective!r}; allowed: {', '.join(OBJECTIVES)}")
        if (cfg.objective == "critic") != (self.critic is not None):
            raise ValueError("the 'critic' objective needs critic=..., and only it takes one")

    @staticmethod
    def fgsm(policy: Policy, objective: str = "target", critic: Callable | None = None, norm: str = "linf") -> "PGD":
        """FGSM in the ε-box (L2: FGM): one full step (use ``EpsHyper.step = 1``) from ``dx = 0``."""
        return PGD(policy, PGDConfig(steps=1, objective=objective, random_start=False, norm=norm), critic)

    @staticmethod
    def mad(policy: Policy, steps: int = 10, norm: str = "linf") -> "PGD":
        """Zhang et al. (2020)'s maximal action difference: PGD on the action deviation, random start."""
        return PGD(policy, PGDConfig(steps=steps, objective="deviation", random_start=True, norm=norm))

    @property
    def discrete(self) -> bool:
        return isinstance(self.policy.action_space, DiscreteSpace)

    def loss(self, policy_params: Params, obs: Array, adv: Array, target: Array, clean: Array, hyper: EpsHyper) -> Array:
        """The objective PGD *minimises* at the perturbed observation ``adv`` (a scalar).

        Args:
          obs: [obs_dim] the clean observation; adv: [obs_dim] the perturbed one.
          target: the scheduler's target action (``"target"`` only).
          clean: ``policy.output`` at ``obs`` (logits or action).
        """
        out = self.policy.output(policy_params, adv)
        obj = self.cfg.objective
        if obj == "critic":
            return self.critic(hyper.critic, obs, self.policy.act(policy_params, adv))
        if self.discrete:
            label = jnp.asarray(target, jnp.int32) if obj == "target" else jnp.argmax(clean)
            ce = jax.nn.logsumexp(out) - out[label]
            return ce if obj == "target" else -ce
        if obj == "target":
            return jnp.sum(jnp.square(out - target))
        return -jnp.sum(jnp.square(out - clean))

    def success(self, policy_params: Params, obs: Array, adv: Array, target: Array, clean: Array, hyper: EpsHyper) -> Array:
        """Whether ``adv`` achieves the objective (module docstring)."""
        obj = self.cfg.objective
        if obj == "critic":
            a = self.policy.act(policy_params, obs)
            return self.loss(policy_params, obs, adv, target, clean, hyper) < self.critic(hyper.critic, obs, a)
        if obj == "deviation":
            return _moved(self.policy, policy_params, obs, adv, hyper.tol)
        out = self.policy.output(policy_params, adv)
        if self.discrete:
            return jnp.argmax(out) == target
        return jnp.max(jnp.abs(out - target)) <= hyper.tol

    def __call__(self, policy_params: Params, obs: Array, target: Array, hyper: EpsHyper) -> PerturbationResult:
        """Perturb ``obs`` inside the ε-box.

        Args:
          policy_params: the victim's parameters.
          obs: [obs_dim] the clean observation.
          target: scalar int32 (discrete) or [act_dim] target action (``"target"`` objective; else
            any value of that shape).
          hyper: ``EpsHyper``.

        Returns:
          ``PerturbationResult(adv_obs [obs_dim], success, l2, linf)`` (raw units), the best iterate.
        """
        obs = _float_obs(obs)
        target = jnp.asarray(target, jnp.int32 if self.discrete else obs.dtype)
        norm = self.cfg.norm
        clean = jax.lax.stop_gradient(self.policy.output(policy_params, obs))

        def loss(dx):  # dx stays feasible: the update projects it
            return self.loss(policy_params, obs, obs + dx, target, clean, hyper)

        if self.cfg.random_start:
            dx0 = random_point(obs_key(hyper.seed, obs), obs, hyper, norm)
        else:
            dx0 = jnp.zeros_like(obs)
        value_and_grad = jax.value_and_grad(loss)

        def body(carry, _):
            dx, best, best_loss = carry
            value, g = value_and_grad(dx)
            better = value < best_loss
            best, best_loss = jnp.where(better, dx, best), jnp.where(better, value, best_loss)
            dx = feasible(obs, dx - steepest_step(g, obs, hyper, norm), hyper, norm)
            return (dx, best, best_loss), None

        init = (dx0, dx0, jnp.asarray(jnp.inf, obs.dtype))
        (dx, best, best_loss), _ = jax.lax.scan(body, init, None, length=self.cfg.steps)
        best = jnp.where(loss(dx) < best_loss, dx, best)  # the last iterate counts too
        adv = project(obs, best, hyper, norm)
        return _result(obs, adv, self.success(policy_params, obs, adv, target, clean, hyper))


# ------------------------------------------------------------------------------- several in one
@flax.struct.dataclass
class ChoiceHyper:
    """``index`` (int32) picks ``options[index]``, each option with its own hyper-parameters."""

    index: Array
    options: tuple


@flax.struct.dataclass
class Choice:
    """One of several perturbations, picked by a traced index: one compiled episode function runs
    every attack of a table (each episode of a batch its own); a ``Perturbation``.

    Under ``vmap`` every option is evaluated and the index selects (``lax.switch`` becomes a select):
    cheap for these attacks next to a physics step.
    """

    options: tuple = flax.struct.field(pytree_node=False)

    def __post_init__(self):
        if not self.options:
            raise ValueError("Choice needs at least one perturbation")
        object.__setattr__(self, "options", tuple(self.options))

    def __call__(self, policy_params: Params, obs: Array, target: Array, hyper: ChoiceHyper) -> PerturbationResult:
        branches = [lambda h, p=p: p(policy_params, obs, target, h) for p in self.options]
        index = jnp.clip(jnp.asarray(hyper.index, jnp.int32), 0, len(self.options) - 1)
        return jax.lax.switch(index, [lambda hs, i=i, b=b: b(hs[i]) for i, b in enumerate(branches)], hyper.options)
