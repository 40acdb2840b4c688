"""The attacked episode: when-to-attack (a ``Scheduler``) + how-to-attack (a ``Perturbation``), jitted.

At each step of a batch of B episodes:

1. where no attack plan is in progress and the budget allows, the scheduler decides whether to attack
   and commits an N-step plan of target actions;
2. on attacked steps the perturbation (C&W) crafts ``obs + dx`` so the victim's policy outputs the
   planned target (or, in ``force`` mode, the target action is imposed directly — an upper bound on
   what a perfect perturbation achieves);
3. the victim acts on what it sees and the environment steps.

The whole episode is one ``lax.scan`` over steps; the batch is ``vmap`` of single-instance code.  The
perturbation only runs (``lax.cond``) on steps where at least one episode of the batch is attacked,
since attacks are rare.  Everything a user sweeps lives in ``AttackParams`` (traced, one compile).
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from cpjax.limits import check_int32, check_memory
from cpjax.types import Array, Env, Params, Perturbation, PerturbationResult, Policy, PyTree, Scheduler


@flax.struct.dataclass
class EpisodeConfig:
    """Static episode settings."""

    max_steps: int = flax.struct.field(pytree_node=False, default=400)
    force: bool = flax.struct.field(pytree_node=False, default=False)  # impose a' without perturbing
    record: bool = flax.struct.field(pytree_node=False, default=False)  # return per-step traces


@flax.struct.dataclass
class AttackParams:
    """Traced parameters of attacked episodes: unbatched (one value for every episode of the batch)
    or with a leading ``[B]`` axis on every leaf (one value per episode); ``run`` tells them apart by
    the shape of ``budget``.  ``perturb`` is not needed in force mode."""

    scheduler: PyTree  # e.g. CPParams(delta, predictor params)
    budget: Array  # int32: maximum number of attacked steps in the episode
    perturb: PyTree = None  # e.g. CWHyper; None in force mode


@flax.struct.dataclass
class EpisodeMetrics:
    """Per-episode results (each field a scalar, or [B] for a batch)."""

    ret: Array  # undiscounted return
    steps: Array  # steps survived
    attacked: Array  # number of attacked steps
    perturb_success: Array  # attacked steps where the victim output reached the target
    l2_sum: Array  # sum of ||dx||_2 (dx: the perturbation) over attacked steps
    linf_max: Array  # max ||dx||_inf over attacked steps
    crashed: Array  # the episode ended by failure (not by the step limit)
    first_attack: Array  # step of the first attack, -1 if none
    invalid_obs: Array = 0  # steps whose observation held NaN / inf (the decisions there are void)
    attack_mask: Array = None  # [max_steps] bool, True at the attacked steps ([B, max_steps] for a batch)

    @property
    def attack_rate(self) -> Array:
        return self.attacked / jnp.maximum(self.steps, 1)

    @property
    def success_rate(self) -> Array:
        return self.perturb_success / jnp.maximum(self.attacked, 1)

    @property
    def l2_mean(self) -> Array:
        return self.l2_sum / jnp.maximum(self.attacked, 1)


@flax.struct.dataclass
class _Carry:
    env_state: PyTree
    obs: Array
    plan: Array  # [N, *action_shape]
    plan_pos: Array  # int32, N = no plan in progress
    t: Array
    alive: Array
    m: EpisodeMetrics


class NoAttack:
    """A scheduler that never attacks (the unattacked reference runs through the same code)."""

    def __init__(self, policy: Policy, horizon: int = 1):
        self.horizon = horizon
        self.policy = policy

    def decide(self, params, key, env_state, obs, t, victim_params):
        from cpjax.types import AttackDecision

        plan = jnp.zeros((self.horizon,) + self.policy.action_space.shape,
                         jnp.int32 if self.policy.action_space.discrete else jnp.float32)
        return AttackDecision(attack=jnp.bool_(False), plan=plan, score=jnp.float32(0.0))


def _init(env: Env, env_params, scheduler: Scheduler, policy: Policy, key, max_steps: int) -> _Carry:
    obs, state = env.reset(key, env_params)
    space = policy.action_space
    plan = jnp.zeros((scheduler.horizon,) + space.shape, jnp.int32 if space.discrete else jnp.float32)
    z = jnp.int32(0)
    m = EpisodeMetrics(
        ret=jnp.float32(0.0), steps=z, attacked=z, perturb_success=z, l2_sum=jnp.float32(0.0),
        linf_max=jnp.float32(0.0), crashed=jnp.bool_(False), first_attack=jnp.int32(-1), invalid_obs=z,
        attack_mask=jnp.zeros((max_steps,), bool),
    )
    return _Carry(state, obs, plan, jnp.int32(scheduler.horizon), z, jnp.bool_(True), m)


def check_episode_batch(b: int, max_steps: int, carry: PyTree = None) -> None:
    """Refuse (``ValueError``, at trace time, before any allocation) ``b`` episodes of ``max_steps``
    whose per-step keys, and with ``carry`` (the batch's carry) the recorded traces, exceed memory."""
    check_int32("max_steps", max_steps, 1)
    per_step = 8  # one PRNG key per episode and step
    if carry is not None:  # the trace holds the obs, the env state and a few scalars per episode and step
        per_step += 64 + sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(carry)) // max(b, 1)
    check_memory(f"{b} episodes of {max_steps} steps", b * max_steps * per_step,
                 "lower --max-steps or the number of seeds")


def make_episode_fn(
    cfg: EpisodeConfig,
    env: Env,
    policy: Policy,
    scheduler: Scheduler,
    perturbation: Perturbation | None,
):
    """Builds ``run(keys [B], env_params, victim_params, attack_params [B]) -> (EpisodeMetrics [B], trace)``.

    ``attack_params`` is unbatched (one value for all B episodes) or carries a leading batch axis on
    every leaf (one value per episode).
    Jit the returned function once and call it for every sweep value: nothing is recompiled.
    ``trace`` is ``None`` unless ``cfg.record``; then a dict of ``[T, B]`` arrays: ``obs``
    ``[T, B, obs_dim]``, ``attacked``, ``score`` (the scheduler's criterion), ``reward``, ``alive``,
    ``action`` (taken by the victim), ``target`` (the plan's action) and ``state`` (the env state
    before the step, for plots of where the attack happened).
    """
    if perturbation is None and not cfg.force:
        raise ValueError("a perturbation is required unless cfg.force=True (impose the target action)")
    n = scheduler.horizon

    # a scheduler that observes its remaining budget (the antagonist) declares it and gets the count
    wants_count = bool(getattr(scheduler, "wants_attack_count", False))
    gate = getattr(scheduler, "gate", None)

    def decide(params, key, c: _Carry, vp):
        if wants_count:
            return scheduler.decide(params.scheduler, key, c.env_state, c.obs, c.t, vp, attacked=c.m.attacked)
        return scheduler.decide(params.scheduler, key, c.env_state, c.obs, c.t, vp)

    def perturb(vp, params, obs, target):
        return perturbation(vp, obs, target, params.perturb)

    def run(keys: Array, env_params: PyTree, victim_params: Params, params: AttackParams):
        b = keys.shape[0]
        if jnp.ndim(params.budget) == 0:  # unbatched: the same parameters for every episode
            params = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (b,) + jnp.shape(x)), params)
        k_init, k_run = jax.vmap(lambda k: tuple(jax.random.split(k)))(keys)
        carry = jax.vmap(lambda k: _init(env, env_params, scheduler, policy, k, cfg.max_steps))(k_init)
        check_episode_batch(b, cfg.max_steps, carry if cfg.record else None)
        step_keys = jax.vmap(lambda k: jax.random.split(k, cfg.max_steps))(k_run).swapaxes(0, 1)

        def step(c: _Carry, keys_t):
            k_dec, k_env = jax.vmap(lambda k: tuple(jax.random.split(k)))(keys_t)
            idle = c.plan_pos >= n
            can = idle & c.alive & (c.m.attacked < params.budget)
            if gate is not None:  # a scheduler that knows in advance when it may attack
                can = can & jax.vmap(gate)(params.scheduler, c.t)

            def do_decide(_):
                return jax.vmap(decide, in_axes=(0, 0, 0, None))(params, k_dec, c, victim_params)

            def no_decision(_):
                shapes = jax.eval_shape(do_decide, None)
                return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

            # the scheduler (K candidate rollouts for CP) only runs when some episode may start an attack
            dec = jax.lax.cond(jnp.any(can), do_decide, no_decision, None)
            start = can & dec.attack
            plan = jnp.where(start.reshape((b,) + (1,) * (c.plan.ndim - 1)), dec.plan, c.plan)
            plan_pos = jnp.where(start, 0, c.plan_pos)
            attacking = (plan_pos < n) & c.alive & (c.m.attacked < params.budget)
            target = jax.vmap(lambda p, i: p[jnp.minimum(i, n - 1)])(plan, plan_pos)

            if cfg.force:
                seen = c.obs
                res = PerturbationResult(seen, jnp.ones((b,), bool), jnp.zeros((b,)), jnp.zeros((b,)))
            else:
                def do_perturb(_):
                    return jax.vmap(perturb, in_axes=(None, 0, 0, 0))(victim_params, params, c.obs, target)

                def skip(_):
                    return PerturbationResult(c.obs, jnp.zeros((b,), bool), jnp.zeros((b,)), jnp.zeros((b,)))

                res = jax.lax.cond(jnp.any(attacking), do_perturb, skip, None)
                seen = jnp.where(attacking[:, None], res.adv_obs, c.obs)
            action = jax.vmap(policy.act, in_axes=(None, 0))(victim_params, seen)
            if cfg.force:
                action = jnp.where(attacking.reshape((b,) + (1,) * (action.ndim - 1)), target.astype(action.dtype), action)
            obs, state, reward, done, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                k_env, c.env_state, action, env_params
            )
            alive = c.alive
            crashed = info.get("crashed", done & ~info.get("truncated", jnp.zeros_like(done)))
            m = c.m
            ok = attacking & res.success
            m = EpisodeMetrics(
                ret=m.ret + jnp.where(alive, reward, 0.0),
                steps=m.steps + alive.astype(jnp.int32),
                attacked=m.attacked + attacking.astype(jnp.int32),
                perturb_success=m.perturb_success + ok.astype(jnp.int32),
                l2_sum=m.l2_sum + jnp.where(attacking, res.l2, 0.0),
                linf_max=jnp.maximum(m.linf_max, jnp.where(attacking, res.linf, 0.0)),
                crashed=m.crashed | (alive & done & crashed),
                first_attack=jnp.where((m.first_attack < 0) & attacking, c.t, m.first_attack),
                invalid_obs=m.invalid_obs + (alive & ~jnp.all(jnp.isfinite(c.obs), axis=-1)).astype(jnp.int32),
                attack_mask=m.attack_mask | (attacking[:, None] & (jnp.arange(cfg.max_steps) == c.t[:, None])),
            )
            new = _Carry(
                env_state=state,
                obs=obs,
                plan=plan,
                plan_pos=plan_pos + attacking.astype(jnp.int32),
                t=c.t + 1,
                alive=alive & ~done,
                m=m,
            )
            # a finished episode stays frozen: its state is not advanced further
            new = jax.tree.map(
                lambda x_new, x_old: jnp.where(alive.reshape((b,) + (1,) * (x_new.ndim - 1)), x_new, x_old),
                new, c,
            )
            new = new.replace(m=m, alive=alive & ~done, t=c.t + 1)
            trace = None
            if cfg.record:
                trace = {
                    "obs": c.obs, "attacked": attacking, "score": dec.score, "reward": reward,
                    "alive": alive, "action": action, "target": target, "state": c.env_state,
                }
            return new, trace

        final, trace = jax.lax.scan(step, carry, step_keys)
        return final.m, trace

    return run
