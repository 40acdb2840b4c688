"""The fast gradient sign method (FGSM) on a victim's policy network, as a ``Perturbation``.

Huang et al. (2017, "Adversarial Attacks on Neural Network Policies") perturb every observation
with one L-inf gradient-sign step, ``dx = eps * sign(grad)``; Sun et al. cite it as the
attack-every-step starting point of the field.  Here it is a cheap how-to-attack baseline.
This module implements it for ONE observation; batch it with ``jax.vmap`` at the edge::

    attack = FGSM(policy, FGSMConfig(targeted=False))
    hyper = FGSMHyper(eps=0.05, obs_low=env_low, obs_high=env_high)
    res = jax.vmap(attack, in_axes=(None, 0, 0, None))(params, obs_b, targets_b, hyper)

The step is then clipped into the observation box; the result satisfies
``||adv_obs - obs||_inf <= eps`` exactly (see ``cpjax.attacks.cw.apply_perturbation``).

What is ascended / descended:

* discrete, untargeted: ascend the cross-entropy ``logsumexp(Z) - Z_a`` of the clean greedy action
  ``a = argmax Z(obs)`` (``target`` is ignored).  Success: the greedy action changed.
* discrete, targeted: descend the cross-entropy of ``target``.  Success: ``argmax Z == target``.
* continuous, targeted: descend ``||pi(obs + dx) - a'||^2``.  Success:
  ``max_j |pi_j - a'_j| <= tol``.
* continuous, untargeted (``target`` is ignored): ``||pi(obs + dx) - pi(obs)||^2`` has zero
  gradient at ``dx = 0``, so the gradient sign is useless there.  To second order it equals
  ``dx^T J^T J dx`` with ``J = d pi / d obs`` (``[act_dim, obs_dim]``), which is largest along
  the top right singular vector ``v1`` of ``J``.  The FGSM step is ``eps * sign(v1)`` with the sign
  of ``v1`` chosen (two forward passes) to move the action further in L2, which is deterministic and
  needs no random start and no key; for ``act_dim == 1`` it is exactly ``eps * sign(grad pi)``.
  Success: ``max_j |pi_j(adv_obs) - pi_j(obs)| > tol``.
"""

from __future__ import annotations

import math

import flax.struct
import jax
import jax.numpy as jnp

from cpjax.attacks.cw import apply_perturbation, perturbation_bounds
from cpjax.types import Array, BoxSpace, DiscreteSpace, Params, PerturbationResult, Policy


@flax.struct.dataclass
class FGSMConfig:
    """Static configuration of FGSM.

    Attributes:
      targeted: steer towards ``target`` (True) or away from the clean action (False).
    """

    targeted: bool = flax.struct.field(pytree_node=False, default=False)


@flax.struct.dataclass
class FGSMHyper:
    """Traced hyper-parameters of FGSM (sweeping them does not recompile).

    Attributes:
      eps: the L-inf budget of the single step (>= 0).
      tol: continuous policies: the action distance that counts as "reached" (targeted) or as
        "changed" (untargeted).
      obs_low: scalar or ``[obs_dim]`` lower bound of the observation box (``-inf`` allowed).
      obs_high: scalar or ``[obs_dim]`` upper bound of the observation box (``inf`` allowed).
    """

    eps: Array | float = 0.1
    tol: Array | float = 0.05
    obs_low: Array | float = -math.inf
    obs_high: Array | float = math.inf


def _cross_entropy(logits: Array, action: Array) -> Array:
    return jax.nn.logsumexp(logits) - logits[action]


@flax.struct.dataclass
class FGSM:
    """One-step L-inf gradient-sign perturbation; satisfies ``cpjax.types.Perturbation``.

    A frozen dataclass whose fields are static: equal configurations are equal and hash alike, so
    it can be a static argument of ``jax.jit``.  See the module docstring for what is ascended in
    each case.

    Attributes:
      policy: the victim; ``policy.output`` (logits or the squashed action) is attacked.
      cfg: the static configuration.
    """

    policy: Policy = flax.struct.field(pytree_node=False)
    cfg: FGSMConfig = flax.struct.field(pytree_node=False, default=FGSMConfig())

    def __post_init__(self):
        space = getattr(self.policy, "action_space", None)
        if not isinstance(space, (BoxSpace, DiscreteSpace)):
            raise TypeError(
                f"FGSM needs a policy with a BoxSpace or DiscreteSpace action_space, got {space!r}."
            )

    @property
    def discrete(self) -> bool:
        return isinstance(self.policy.action_space, DiscreteSpace)

    def direction(self, policy_params: Params, obs: Array, target: Array) -> Array:
        """The signed step direction in ``{-1, 0, 1}^obs_dim`` (before scaling by ``eps``).

        Args:
          policy_params: the victim's parameters.
          obs: [obs_dim] the clean observation.
          target: scalar int or [act_dim]; ignored when untargeted.

        Returns:
          [obs_dim] ``sign`` of the ascent direction of the FGSM objective.
        """

        def out(x):
            return self.policy.output(policy_params, x)

        if self.discrete:
            action = target if self.cfg.targeted else jnp.argmax(out(obs))
            g = jax.grad(lambda x: _cross_entropy(out(x), action))(obs)
            return -jnp.sign(g) if self.cfg.targeted else jnp.sign(g)
        if self.cfg.targeted:
            g = jax.grad(lambda x: jnp.sum(jnp.square(out(x) - target)))(obs)
            return -jnp.sign(g)
        jac = jax.jacrev(out)(obs)  # [act_dim, obs_dim]
        _, _, vt = jnp.linalg.svd(jac, full_matrices=False)
        return jnp.sign(vt[0])

    def __call__(
        self, policy_params: Params, obs: Array, target: Array, hyper: FGSMHyper = FGSMHyper()
    ) -> PerturbationResult:
        """Perturb ``obs`` by one gradient-sign step of L-inf size ``hyper.eps``.

        Args:
          policy_params: the victim's parameters.
          obs: [obs_dim] the clean observation.
          target: scalar int32 action (discrete) or [act_dim] action (continuous); ignored when
            untargeted (pass any value of the right shape).
          hyper: ``FGSMHyper`` traced budget, tolerance and observation box.

        Returns:
          ``PerturbationResult(adv_obs [obs_dim], success bool, l2, linf)``.
        """
        obs = jnp.asarray(obs)
        if not jnp.issubdtype(obs.dtype, jnp.floating):
            obs = obs.astype(jnp.float32)
        target = jnp.asarray(target, jnp.int32 if self.discrete else obs.dtype)
        lower, upper = perturbation_bounds(obs, hyper.obs_low, hyper.obs_high, hyper.eps)

        def out(x):
            return self.policy.output(policy_params, x)

        def perturb(dx):
            dx = jnp.clip(dx, lower, upper)
            return apply_perturbation(obs, dx, hyper.obs_low, hyper.obs_high, hyper.eps)

        step = jnp.nan_to_num(hyper.eps * self.direction(policy_params, obs, target))
        clean = out(obs)
        if self.discrete:
            adv = perturb(step)
            action = jnp.argmax(out(adv))
            success = action == target if self.cfg.targeted else action != jnp.argmax(clean)
        elif self.cfg.targeted:
            adv = perturb(step)
            success = jnp.max(jnp.abs(out(adv) - target)) <= hyper.tol
        else:  # the sign of the singular vector is arbitrary: keep the step that moves pi more
            adv_p, adv_m = perturb(step), perturb(-step)
            out_p, out_m = out(adv_p), out(adv_m)
            plus = jnp.sum(jnp.square(out_p - clean)) >= jnp.sum(jnp.square(out_m - clean))
            adv = jnp.where(plus, adv_p, adv_m)
            success = jnp.max(jnp.abs(jnp.where(plus, out_p, out_m) - clean)) > hyper.tol
        d = adv - obs
        return PerturbationResult(
            adv_obs=adv,
            success=success,
            l2=jnp.sqrt(jnp.sum(jnp.square(d))),
            linf=jnp.max(jnp.abs(d)),
        )
