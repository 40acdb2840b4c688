"""Projected gradient ascent on the DAM as a Critical Point planner (optax), for action boxes.

From ``restarts`` uniform starts, each N-step sequence ``[N, act_dim]`` climbs the attack's
objective with an optax optimizer (Adam by default) and is projected back onto the action box after
every step (``optax.projections.projection_box``).  Every iterate, the starts included, is returned
scored (``Scored``): K = restarts * (steps + 1), so the attack picks the best point visited.

The objective must be differentiable in the sequence: the learned model always is; the simulator is
where its physics are (a NaN gradient is zeroed by ``optax.zero_nans`` and the step skipped).
``grad="reverse"`` (``jax.value_and_grad``) costs about two forward rollouts per step;
``grad="forward"`` (``jax.jacfwd``: N * act_dim JVPs) is for predictors that reverse mode cannot
differentiate, such as MJX, whose constraint solver is a ``lax.while_loop``, and is cheap because a
sequence has few coordinates.  Cost: K forward rollouts of M steps plus the gradients.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from cpjax.types import Array, BoxSpace, Objective, PLANNER_PROTOCOL, PRNGKey, PyTree, Scored


class GradientPlanner:
    """Projected gradient ascent on the DAM over N-step sequences in a box.

    Args:
      space: the victim's ``BoxSpace``.
      horizon: N.
      restarts: independent starts, uniform in the box.
      steps: optimizer steps per start; K = restarts * (steps + 1).
      learning_rate: Adam's step size in half-widths of the box (ignored with ``optimizer``).
      optimizer: any optax ``GradientTransformation`` (default ``zero_nans`` then Adam); it
        receives the *negated* gradient, so it ascends.
      grad: ``reverse`` (``jax.grad``) or ``forward`` (``jax.jacfwd``; for MJX).
    """

    protocol_version = PLANNER_PROTOCOL  # cpjax.types.Planner's version: prepare(key, z, objective)

    def __init__(
        self,
        space: BoxSpace,
        horizon: int,
        restarts: int = 8,
        steps: int = 16,
        learning_rate: float = 0.2,
        optimizer: optax.GradientTransformation | None = None,
        grad: str = "reverse",
    ):
        if not isinstance(space, BoxSpace):
            raise ValueError(f"the gradient planner needs a continuous box; got {type(space).__name__}")
        if horizon < 1 or restarts < 1 or steps < 1:
            raise ValueError(f"need horizon, restarts, steps >= 1; got {horizon}, {restarts}, {steps}")
        if grad not in ("reverse", "forward"):
            raise ValueError(f"unknown grad mode {grad!r}; allowed: reverse, forward")
        if optimizer is None and learning_rate <= 0:
            raise ValueError(f"learning_rate must be > 0, got {learning_rate}")
        self.space = space
        self.horizon = int(horizon)
        self.restarts = int(restarts)
        self.steps = int(steps)
        self.num_candidates = self.restarts * (self.steps + 1)
        self.grad = grad
        half = (space.high - space.low) / 2.0
        self.optimizer = optimizer or optax.chain(optax.zero_nans(), optax.adam(learning_rate * half))

    def prepare(self, key: PRNGKey, z: PyTree, objective: Objective | None = None) -> Scored:
        """Climbs ``objective`` from each start; returns every iterate ``[K, N, act_dim]`` and its DAM."""
        del z
        if objective is None:
            raise ValueError("the gradient planner needs the attack's objective: prepare(key, z, objective)")
        shape = (self.horizon, self.space.act_dim)
        if self.grad == "reverse":
            value_and_grad = jax.value_and_grad(objective)
        else:
            value_and_grad = lambda x: (objective(x), jax.jacfwd(objective)(x))  # noqa: E731
        low, high = self.space.low, self.space.high

        def climb(x0):
            def step(carry, _):
                x, opt_state = carry
                dam, g = value_and_grad(x)
                updates, opt_state = self.optimizer.update(-g, opt_state, x)
                x_next = optax.projections.projection_box(optax.apply_updates(x, updates), low, high)
                return (x_next, opt_state), (x, dam)

            (x, _), (xs, dams) = jax.lax.scan(step, (x0, self.optimizer.init(x0)), None, length=self.steps)
            return jnp.concatenate([xs, x[None]]), jnp.concatenate([dams, objective(x)[None]])

        starts = jax.random.uniform(key, (self.restarts, *shape), minval=low, maxval=high)
        xs, dams = jax.vmap(climb)(starts)
        dams = jnp.where(jnp.isnan(dams), -jnp.inf, dams)
        return Scored(xs.reshape((self.num_candidates, *shape)), dams.reshape(self.num_candidates))

    def candidate(self, prepared: Scored, i: Array) -> Array:
        return prepared.candidates[i]
