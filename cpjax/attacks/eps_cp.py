"""The Critical Point attack under an ε-bounded perturbation: plan only over what ε can make the victim do.

``CriticalPoint`` plans over target actions and lets the perturbation force them; under the
literature's ε (SA-PPO's L-inf ball on the normalised observation) a target such as a corner of the
action box is usually out of reach, so the DAM it was chosen for never happens.  ``EpsCriticalPoint``
wraps a ``CriticalPoint``: at each decision, for every candidate aim its planner proposes, the ε-box
perturbation (``cpjax.attacks.pgd.PGD``, targeted) is run toward the aim — batched over candidates —
and the action the victim then takes, not the aim, is what the predictor's rollout forces and DAM
scores (``cpjax.planners.reachable.Reachable``).  The plan it commits to holds the chosen *aims*:
in the episode the same deterministic perturbation, aimed at the same action from the same
observation, reproduces the perturbation and hence the reached action it was scored with.  (So run
it with a perturbation, never in the driver's force mode, which would impose the aim itself.)

For N > 1 the later steps of a candidate are reached from the predictor's observations (the
learned model's by default), where the perturbation of the real episode will act on the real ones.

Its traced parameters are ``EpsCPParams(cp=CPParams(Δ, predictor), perturb=the perturbation's
hyper-parameters)`` — the same ``EpsHyper`` the episode driver gets in ``AttackParams.perturb``.
"""

from __future__ import annotations

import copy

import flax.struct
import jax
import jax.numpy as jnp

from cpjax.attacks.critical_point import CPParams, CriticalPoint
from cpjax.planners.reachable import Reachable
from cpjax.types import Array, AttackDecision, Params, Perturbation, PyTree


@flax.struct.dataclass
class EpsCPParams:
    """Traced parameters: CP's (Δ, predictor) and the perturbation's hyper-parameters (ε, box, ...)."""

    cp: CPParams
    perturb: PyTree


class EpsCriticalPoint:
    """The ε-bounded Critical Point attack; satisfies ``cpjax.types.Scheduler``.

    Args:
      cp: a ``CriticalPoint``; its planner proposes the aims (e.g. the box vertices).
      perturbation: the bounded ``Perturbation`` (deterministic given its inputs, as ``PGD`` is).
      batch_size: aims reached at once (``Reachable``); 0: all K together.
    """

    def __init__(self, cp: CriticalPoint, perturbation: Perturbation, batch_size: int = 0):
        if not isinstance(cp, CriticalPoint):
            raise TypeError(f"EpsCriticalPoint wraps a CriticalPoint, got {type(cp).__name__}")
        self.cp = cp
        self.perturbation = perturbation
        self.batch_size = int(batch_size)
        self.horizon = cp.horizon
        self.policy = cp.policy

    def reach(self, params: EpsCPParams, victim_params: Params, obs: Array, z0: PyTree, aims: Array) -> Array:
        """The actions the perturbation makes the victim take when it aims at ``aims``.

        Args:
          obs: [obs_dim] the clean observation at the decision (perturbed for the first step).
          z0: the predictor's planning state there; later steps perturb its predicted observations.
          aims: [N, *action_shape] the aimed actions.
        Returns:
          [N, *action_shape] the reached actions (in the aims' dtype).
        """
        pred, pp = self.cp.predictor, params.cp.predictor

        def body(z, inp):
            i, aim = inp
            seen = jnp.where(i == 0, obs, pred.observe(pp, z))
            adv = self.perturbation(victim_params, seen, aim, params.perturb).adv_obs
            a = self.policy.act(victim_params, adv).astype(aims.dtype)
            return pred.step(pp, z, a), a

        _, reached = jax.lax.scan(body, z0, (jnp.arange(aims.shape[0]), aims))
        return reached

    def planning_attack(self, params: EpsCPParams, env_state: PyTree, obs: Array, victim_params: Params) -> CriticalPoint:
        """The wrapped ``CriticalPoint`` with its planner made ``Reachable`` at this decision."""
        z0 = self.cp.predictor.init(params.cp.predictor, env_state, obs)
        attack = copy.copy(self.cp)
        attack.planner = Reachable(self.cp.planner, lambda aims: self.reach(params, victim_params, obs, z0, aims),
                                   self.batch_size)
        return attack

    def plan(self, params: EpsCPParams, key: jax.Array, env_state: PyTree, obs: Array, victim_params: Params) -> AttackDecision:
        """``AttackDecision(attack, plan = the chosen aims [N, ...], score = DAM of what they reach)``."""
        return self.planning_attack(params, env_state, obs, victim_params).plan(
            params.cp, key, env_state, obs, victim_params)

    def decide(self, params: EpsCPParams, key, env_state, obs, t, victim_params) -> AttackDecision:
        """``Scheduler`` protocol."""
        del t
        return self.plan(params, key, env_state, obs, victim_params)
