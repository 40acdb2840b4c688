"""The attacked episode as a Python loop, for environments that cannot be jitted (the real TORCS).

Same semantics as ``cpjax.attacks.episode.make_episode_fn`` step for step: the same key
derivation (``k_init, k_run = split(key)``; one ``k_dec, k_env`` per step), the scheduler's
``decide`` only where no plan is in progress, the budget allows and the optional ``gate`` opens;
N-step plans; C&W (or force mode, the target imposed); the same ``EpisodeMetrics``.  Only the
pieces that touch no env state are jitted: ``scheduler.decide``, the perturbation and the policy.

``cpjax.protocol.host.HostStudy`` is ``cpjax.protocol.study.Study`` with this driver in place of
the jitted one, so the protocol (tuning / test seeds, the matched random-timing control, the summaries and tests) is
the very same code.  On the JAX driving env both drivers give the same rows for the same seeds
(``tests/test_host_episode.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.attacks.episode import AttackParams, EpisodeConfig, EpisodeMetrics
from cpjax.types import Env, Perturbation, Policy, Scheduler


@jax.jit
def _episode_keys(key: jax.Array, max_steps_proto: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(k_init, k_dec [T], k_env [T])`` exactly as the jitted driver derives them."""
    k_init, k_run = jax.random.split(key)
    step_keys = jax.random.split(k_run, max_steps_proto.shape[0])
    k_dec, k_env = jax.vmap(lambda k: tuple(jax.random.split(k)))(step_keys)
    return k_init, k_dec, k_env


@dataclass
class HostEpisode:
    """``run(key, env_params, victim_params, params) -> (EpisodeMetrics (scalars), trace | None)``.

    Args:
      cfg: ``EpisodeConfig`` (max_steps, force, record).
      env: any ``Env``; stepped eagerly (jitted when ``getattr(env, "jittable", True)``).
      policy, scheduler, perturbation: as ``make_episode_fn``.
    ``params`` is an unbatched ``AttackParams`` of one episode.  ``trace`` (``cfg.record``) is a
    dict of ``[T, ...]`` numpy arrays over the steps run: ``obs``, ``attacked``, ``score``,
    ``reward``, ``action``, ``target``.
    """

    cfg: EpisodeConfig
    env: Env
    policy: Policy
    scheduler: Scheduler
    perturbation: Perturbation | None

    def __post_init__(self):
        if self.perturbation is None and not self.cfg.force:
            raise ValueError("a perturbation is required unless cfg.force=True (impose the target action)")
        sched = self.scheduler
        self._wants_count = bool(getattr(sched, "wants_attack_count", False))
        gate = getattr(sched, "gate", None)
        self._gate = None if gate is None else jax.jit(gate)
        if self._wants_count:
            self._decide = jax.jit(lambda p, k, s, o, t, vp, a: sched.decide(p, k, s, o, t, vp, attacked=a))
        else:
            self._decide = jax.jit(lambda p, k, s, o, t, vp, a: sched.decide(p, k, s, o, t, vp))
        self._act = jax.jit(self.policy.act)
        self._perturb = None if self.perturbation is None else jax.jit(self.perturbation)
        jittable = getattr(self.env, "jittable", True)
        self._step = jax.jit(self.env.step) if jittable else self.env.step
        self._reset = jax.jit(self.env.reset) if jittable else self.env.reset
        space = self.policy.action_space
        self._plan0 = np.zeros((sched.horizon,) + space.shape, np.int32 if space.discrete else np.float32)

    def compiles(self) -> int:
        """Compilations of the decision function so far (1 for a whole sweep)."""
        return self._decide._cache_size()

    def __call__(self, key, env_params, victim_params, params: AttackParams):
        cfg, n = self.cfg, self.scheduler.horizon
        k_init, k_dec, k_env = _episode_keys(key, jnp.zeros((cfg.max_steps,)))
        obs, state = self._reset(k_init, env_params)
        budget = int(params.budget)
        plan, plan_pos = self._plan0, n
        ret, steps, attacked, success, l2_sum, linf_max = 0.0, 0, 0, 0, 0.0, 0.0
        crashed, first_attack = False, -1
        attack_mask = np.zeros((cfg.max_steps,), bool)
        trace = {k: [] for k in ("obs", "attacked", "score", "reward", "action", "target")} if cfg.record else None
        for t in range(cfg.max_steps):
            can = plan_pos >= n and attacked < budget
            if can and self._gate is not None:
                can = bool(self._gate(params.scheduler, jnp.int32(t)))
            score = 0.0
            if can:
                dec = self._decide(params.scheduler, k_dec[t], state, obs, jnp.int32(t), victim_params,
                                   jnp.int32(attacked))
                score = float(dec.score)
                if bool(dec.attack):
                    plan, plan_pos = np.asarray(dec.plan), 0
            attacking = plan_pos < n and attacked < budget
            target = plan[min(plan_pos, n - 1)]
            seen = obs
            if attacking and cfg.force:
                action, ok, l2, linf = target, True, 0.0, 0.0
            else:
                ok, l2, linf = False, 0.0, 0.0
                if attacking:
                    res = self._perturb(victim_params, obs, jnp.asarray(target), params.perturb)
                    seen, ok, l2, linf = res.adv_obs, bool(res.success), float(res.l2), float(res.linf)
                action = np.asarray(self._act(victim_params, seen))
            obs_next, state, reward, done, info = self._step(k_env[t], state, action, env_params)
            done = bool(done)
            crash = bool(info["crashed"]) if "crashed" in info else done and not bool(info.get("truncated", False))
            ret += float(reward)
            steps += 1
            if attacking:
                attacked += 1
                success += int(ok)
                l2_sum += l2
                linf_max = max(linf_max, linf)
                first_attack = t if first_attack < 0 else first_attack
                attack_mask[t] = True
                plan_pos += 1
            if cfg.record:
                for k, v in (("obs", obs), ("attacked", attacking), ("score", score), ("reward", float(reward)),
                             ("action", action), ("target", target)):
                    trace[k].append(np.asarray(v))
            obs = obs_next
            if done:
                crashed = crash
                break
        m = EpisodeMetrics(
            ret=np.float32(ret), steps=np.int32(steps), attacked=np.int32(attacked),
            perturb_success=np.int32(success), l2_sum=np.float32(l2_sum), linf_max=np.float32(linf_max),
            crashed=np.bool_(crashed), first_attack=np.int32(first_attack), attack_mask=attack_mask,
        )
        return m, (None if trace is None else {k: np.stack(v) for k, v in trace.items()})
