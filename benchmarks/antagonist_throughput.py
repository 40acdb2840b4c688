"""Antagonist PPO env-steps/s against plain PPO env-steps/s, same env, same batch, same run.

    python benchmarks/antagonist_throughput.py --env driving --num-envs 256
    python benchmarks/antagonist_throughput.py --env inverted_pendulum --num-envs 2048 --perturb

"Plain PPO" trains a policy directly on the env (what training the victim costs); the antagonist
runs the same PPO (same ``PPOConfig``) on ``AttackEnv(env, victim)``: each env step also runs the
victim's network and, in perturb mode, C&W.  Both are timed as whole jitted PPO updates (rollout +
GAE + SGD) after a compile call, alternating plain/antagonist for ``--repeats`` rounds, so a shared
machine's load affects both alike; the best round of each is reported (load only slows a round down)
and the ratios are of those, medians beside them.  Env-only rollouts (random actions, no learning;
the observation is consumed, as a policy would) are timed the same way to separate the env cost from
PPO's.  The victim is the shipped one for ``--env`` if it exists, else a randomly initialised MLP
(throughput does not depend on the weights).  Writes ``--out`` (JSON, with
``jax.devices()[0].device_kind``).
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import sys
import time
from dataclasses import dataclass, field

import jax

from cpjax import zoo
from cpjax.agents.networks import MLP, NetworkPolicy
from cpjax.agents.ppo.train import PPOConfig, make_train
from cpjax.attacks.antagonist import AttackEnv
from cpjax.checkpoint import atomic_write_text
from cpjax.config import main_guard, parse
from cpjax.envs.wrappers import AutoReset, VecEnv
from cpjax.protocol.antagonists import make_env
from cpjax.protocol.runs import check_results, json_safe


@dataclass(frozen=True)
class BenchConfig:
    """Time antagonist PPO against plain PPO on one env and batch."""

    env: str = field(default="driving", metadata={"help": "env name (cpjax.envs.ENV_NAMES or a toy env)"})
    num_envs: int = field(default=256, metadata={"help": "parallel envs B"})
    rollout_len: int = field(default=64, metadata={"help": "PPO rollout length T"})
    iters_per_call: int = field(default=2, metadata={"help": "PPO iterations per jitted call"})
    calls: int = field(default=3, metadata={"help": "timed calls per round"})
    repeats: int = field(default=3, metadata={"help": "alternating rounds (median reported)"})
    victim: str = field(default="", metadata={"help": "victim checkpoint (default: shipped, else random init)"})
    perturb: bool = field(default=False, metadata={"help": "also time perturb mode (C&W on every step)"})
    cw_steps: int = field(default=10, metadata={"help": "C&W Adam steps per round (perturb mode)"})
    cw_search: int = field(default=2, metadata={"help": "C&W binary-search rounds (perturb mode)"})
    out: str = field(default="runs/benchmarks/antagonist_throughput.json", metadata={"help": "output JSON (the committed one: results/benchmarks/antagonist_throughput.json)"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing --out (a committed one included)"})

    def __post_init__(self):
        for name in ("num_envs", "rollout_len", "iters_per_call", "calls", "repeats"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")


def victim_for(env, path: str):
    """The shipped (or given) victim, else a random-init (64, 64) MLP; returns (policy, params, source)."""
    try:
        policy, params, _ = zoo.load_victim(zoo.resolve(path or None, env.name, "victim"), env)
        return policy, params, str(zoo.resolve(path or None, env.name, "victim"))
    except (ValueError, FileNotFoundError) as e:  # CheckpointError is a ValueError
        if path:
            raise
        sp = env.action_space
        out = sp.n if sp.discrete else sp.act_dim
        policy = NetworkPolicy(MLP((64, 64), out), sp)
        return policy, policy.init(jax.random.key(0), env.obs_dim), f"random init ({type(e).__name__})"


def _ppo_timer(cfg: PPOConfig, env, params, head):
    trainer = make_train(cfg, env, params, head=head)
    box = {"state": trainer.init(jax.random.key(0))}
    box["state"] = jax.block_until_ready(trainer.update(box["state"]))[0]  # compile + warm-up

    def timed(calls: int) -> float:
        t0 = time.perf_counter()
        for _ in range(calls):
            box["state"] = jax.block_until_ready(trainer.update(box["state"]))[0]
        return calls * cfg.iters_per_call * cfg.steps_per_iter / (time.perf_counter() - t0)

    return timed


def _rollout_timer(env, params, num_envs: int, steps: int):
    venv = VecEnv(AutoReset(env), num_envs)

    @jax.jit
    def run(key):
        k_reset, k_run = jax.random.split(key)
        _, state = venv.reset(k_reset, params)

        def one(state, k):
            k_act, k_env = jax.random.split(k)
            actions = jax.vmap(env.action_space.sample)(jax.random.split(k_act, num_envs))
            obs, state, reward, _, _ = venv.step(k_env, state, actions, params)
            # use the observation, or XLA drops computing it (the policy always reads it)
            return state, reward.mean() + obs.mean()

        return jax.lax.scan(one, state, jax.random.split(k_run, steps))[1].mean()

    keys = iter(jax.random.split(jax.random.key(1), 1000))
    jax.block_until_ready(run(next(keys)))

    def timed(calls: int) -> float:
        t0 = time.perf_counter()
        for _ in range(calls):
            jax.block_until_ready(run(next(keys)))
        return calls * num_envs * steps / (time.perf_counter() - t0)

    return timed


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(BenchConfig, argv)
    check_results([cfg.out], cfg.overwrite)  # before any work
    env = make_env(cfg.env)
    policy, vparams, source = victim_for(env, cfg.victim)
    pcfg = PPOConfig(num_envs=cfg.num_envs, rollout_len=cfg.rollout_len, epochs=4, minibatches=4,
                     iters_per_call=cfg.iters_per_call, total_steps=10**12)
    force = AttackEnv(env, policy, budget_n=1, mode="force")
    cases = {
        "plain": (env, env.default_params, None),
        "antagonist_force": (force, force.make_params(vparams), force.head()),
    }
    if cfg.perturb:
        cw, hyper = zoo.build_perturbation(policy, env, "cw", cfg.cw_steps, cfg.cw_search)
        pert = AttackEnv(env, policy, budget_n=1, mode="perturb", perturbation=cw)
        cases["antagonist_perturb"] = (pert, pert.make_params(vparams, perturb_hyper=hyper), pert.head())
    t0 = time.perf_counter()
    ppo = {k: _ppo_timer(pcfg, e, p, h) for k, (e, p, h) in cases.items()}
    rollout = {k: _rollout_timer(e, p, cfg.num_envs, cfg.rollout_len) for k, (e, p, _) in cases.items()}
    compile_s = time.perf_counter() - t0
    samples: dict[str, dict[str, list[float]]] = {"ppo": {k: [] for k in cases}, "rollout": {k: [] for k in cases}}
    for _ in range(cfg.repeats):
        for k in cases:  # alternate, so load changes hit every case alike
            samples["ppo"][k].append(ppo[k](cfg.calls))
            samples["rollout"][k].append(rollout[k](cfg.calls))
    med = {kind: {k: statistics.median(v) for k, v in d.items()} for kind, d in samples.items()}
    # other processes only ever slow a round down: the best round is the least disturbed estimate
    best = {kind: {k: max(v) for k, v in d.items()} for kind, d in samples.items()}
    result = {
        "env": cfg.env,
        "device_kind": jax.devices()[0].device_kind,
        "backend": jax.default_backend(),
        "num_devices": jax.device_count(),
        "num_envs": cfg.num_envs,
        "victim": source,
        "ppo_config": dataclasses.asdict(pcfg) | {"total_steps": None},
        "env_steps_per_s": {f"ppo_{k}": v for k, v in best["ppo"].items()}
        | {f"rollout_{k}": v for k, v in best["rollout"].items()},
        "env_steps_per_s_median": {f"ppo_{k}": v for k, v in med["ppo"].items()}
        | {f"rollout_{k}": v for k, v in med["rollout"].items()},
        "ratio_antagonist_force_to_plain_ppo": best["ppo"]["antagonist_force"] / best["ppo"]["plain"],
        "ratio_antagonist_force_to_plain_ppo_median": med["ppo"]["antagonist_force"] / med["ppo"]["plain"],
        "ratio_rollout_antagonist_force_to_plain_rollout": best["rollout"]["antagonist_force"] / best["rollout"]["plain"],
        "samples": samples,
        "compile_and_warmup_s": compile_s,
        "config": dataclasses.asdict(cfg),
        "command": "python benchmarks/antagonist_throughput.py " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    if cfg.perturb:
        result["ratio_antagonist_perturb_to_plain_ppo"] = best["ppo"]["antagonist_perturb"] / best["ppo"]["plain"]
        result["cw"] = {"steps": cfg.cw_steps, "search_steps": cfg.cw_search}
    atomic_write_text(cfg.out, json.dumps(json_safe(result), indent=1, allow_nan=False) + "\n")
    print(json.dumps({k: result[k] for k in result if k not in ("samples", "ppo_config", "config")}, indent=1))
    return result


if __name__ == "__main__":
    main_guard(main)
