"""Plan only over what a bounded perturbation can make the victim do (a planner wrapping another).

Under an ε-bounded perturbation most target actions are out of reach: the victim cannot be made to
output a corner of its action box by moving its observation ε.  ``Reachable`` keeps another
planner's candidates as *aims* and scores each by the action sequence the perturbation actually
reaches when it aims there: ``DAM(reach(aim))``, where ``reach`` (built by the attack at every
decision, ``cpjax.attacks.eps_cp``) runs the perturbation toward each aimed action and reads the
victim's response.  The aims are what the attack commits to (its plan); the episode's perturbation,
aimed at the same action from the same observation, reproduces the reached action exactly.

An iterative inner planner (CEM, the gradient planner) searches over aims with the composed
objective ``aim -> DAM(reach(aim))``; a lazy one (``Enumerate``, ``RandomShooting``) has its K
aims materialised and reached in vmapped batches of ``batch_size`` (each reach is a PGD, so K is
kept small: the 2^act_dim box vertices by default).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from cpjax.types import Array, Objective, Planner, PLANNER_PROTOCOL, PRNGKey, PyTree, Scored


class Reachable:
    """A ``Planner`` whose candidates are ``inner``'s, each scored by what it reaches.

    Args:
      inner: the planner proposing aims ``[N, *action_shape]``.
      reach: ``aims [N, *action_shape] -> reached [N, *action_shape]``, the actions the bounded
        perturbation makes the victim take when it aims at ``aims`` (single-instance; vmapped here).
      batch_size: aims reached at once (memory); 0: all K together.
    """

    protocol_version = PLANNER_PROTOCOL  # cpjax.types.Planner's version: prepare(key, z, objective)

    def __init__(self, inner: Planner, reach: Callable[[Array], Array], batch_size: int = 0):
        if batch_size < 0:
            raise ValueError(f"batch_size must be >= 0 (0: all at once), got {batch_size}")
        self.inner = inner
        self.reach = reach
        self.batch_size = int(batch_size)
        self.num_candidates = inner.num_candidates
        self.horizon = inner.horizon

    def prepare(self, key: PRNGKey, z: PyTree, objective: Objective | None = None) -> Scored:
        """``Scored(aims [K, N, ...], DAM of what each reaches [K])``."""
        if objective is None:
            raise ValueError("Reachable needs the attack's objective: prepare(key, z, objective)")

        def reached_dam(aims: Array) -> Array:
            return objective(self.reach(aims))

        prepared = self.inner.prepare(key, z, reached_dam)
        if isinstance(prepared, Scored):  # the inner planner already scored its aims by what they reach
            return prepared
        k = self.num_candidates
        aims = jax.vmap(lambda i: self.inner.candidate(prepared, i))(jnp.arange(k, dtype=jnp.int32))
        dams = jax.lax.map(reached_dam, aims, batch_size=self.batch_size or None)
        return Scored(aims, jnp.where(jnp.isnan(dams), -jnp.inf, dams))

    def candidate(self, prepared: Scored, i: Array) -> Array:
        return prepared.candidates[i]
