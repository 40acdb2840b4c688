"""Scaling over devices, in one run: CP candidates, a sweep's episodes, data-parallel PPO on 1, 2, (4) devices.

    # CPU smoke test (forced host devices share the same cores: no speed-up is expected)
    XLA_FLAGS=--xla_force_host_platform_device_count=2 nice python benchmarks/scaling.py --quick
    # 2 GPUs
    python benchmarks/scaling.py --devices 1,2 --cp-k 1000000 --mjx-k 4096 --sweep-seeds 20 \
        --ppo-env hopper --ppo-num-envs 4096 --out results/benchmarks/scaling_gpu.json
    # 4 GPUs: --devices 1,2,4

* ``cp_learned``: ``CriticalPoint.plan`` (jitted) with the shipped driving model and victim, N = 2 over
  an A x A steering grid (K = A^2 close to ``--cp-k``), M = ``--cp-m``, candidates split over the
  devices (``CPConfig.devices``): candidate-steps/s (K * M per decision); the decision (attack, plan)
  is checked to equal the one-device one, its DAM to float rounding (``score_abs_diff_vs_1``).
* ``cp_mjx``: the same on the hopper MJX fork (``SimulatorPredictor``, N = 1, M = 3, ``--mjx-k``
  sampled actions; 0 skips it).
* ``sweep``: ``Study.run`` of ``--sweep-seeds`` seeds for each of ``--sweep-deltas`` Δ values of the
  driving grid (default: all of it) (CP, learned model, budget 3), seeds split over the devices (``Study(devices=d)``):
  episodes/s; the episode metrics are checked to equal the one-device ones.
* ``ppo``: data-parallel PPO (``make_train(..., devices=d)``), the antagonist on ``--ppo-env`` in force
  mode (``--no-ppo-antagonist``: PPO on the env itself): frames (env steps) /s and the time to 8M.

Each figure is the best of ``--repeats`` timed calls after a compile call; ``efficiency`` is
``rate(d) / (d * rate(1))``.  The JSON names every device used.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from cpjax import zoo
from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint
from cpjax.checkpoint import atomic_write_text
from cpjax.config import main_guard, parse
from cpjax.protocol.runs import check_results, json_safe

FRAMES_TARGET = 8_000_000


@dataclass(frozen=True)
class ScalingConfig:
    """Throughput on 1, 2, (4) devices in one run: CP candidates, sweep episodes, data-parallel PPO."""

    devices: str = field(default="1,2,4", metadata={"help": "device counts (comma list; those above jax.device_count() are skipped)"})
    cp_k: int = field(default=40_000, metadata={"help": "learned-model CP candidates K (A x A grid, N = 2)"})
    cp_m: int = field(default=3, metadata={"help": "CP look-ahead M"})
    memory_budget_mb: float = field(default=256.0, metadata={"help": "CP memory budget per chunk"})
    mjx_k: int = field(default=0, metadata={"help": "hopper MJX-fork CP candidates (0: skip)"})
    sweep_seeds: int = field(default=20, metadata={"help": "seeds per sweep batch (0: skip the sweep)"})
    sweep_deltas: int = field(default=0, metadata={"help": "Δ values of the driving grid timed (0: the whole grid)"})
    sweep_max_steps: int = field(default=400, metadata={"help": "episode length of the sweep"})
    perturbation: str = field(default="cw", metadata={"help": "sweep perturbation: cw | force"})
    ppo_env: str = field(default="driving", metadata={"help": "PPO env (cpjax.envs name or a toy env; '' skips PPO)"})
    ppo_antagonist: bool = field(default=True, metadata={"help": "train the antagonist (AttackEnv, force mode) on --ppo-env"})
    ppo_num_envs: int = field(default=1024, metadata={"help": "PPO envs B (split over the devices)"})
    ppo_rollout_len: int = field(default=64, metadata={"help": "PPO rollout length T"})
    ppo_iters: int = field(default=2, metadata={"help": "PPO iterations per timed call"})
    repeats: int = field(default=3, metadata={"help": "timed calls per case (best reported)"})
    quick: bool = field(default=False, metadata={"help": "CPU smoke sizes (small K, 4 seeds x 2 Δ of 40 steps, force, 32 envs)"})
    out: str = field(default="runs/benchmarks/scaling.json", metadata={"help": "output JSON"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing --out (a committed one included)"})

    def __post_init__(self):
        if not _ints(self.devices) or min(_ints(self.devices)) < 1:
            raise ValueError(f"--devices must be a comma list of ints >= 1, got {self.devices!r}")
        if self.perturbation not in ("cw", "force"):
            raise ValueError(f"--perturbation must be cw or force, got {self.perturbation!r}")
        if self.sweep_seeds < 0 or self.sweep_deltas < 0 or self.mjx_k < 0:
            raise ValueError("--sweep-seeds, --sweep-deltas and --mjx-k must be >= 0")
        for name in ("cp_k", "cp_m", "sweep_max_steps", "ppo_num_envs", "ppo_rollout_len", "ppo_iters", "repeats"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.cp_m < 2:
            raise ValueError(f"--cp-m must be >= N = 2, got {self.cp_m}")

    def effective(self) -> "ScalingConfig":
        import dataclasses

        if not self.quick:
            return self
        return dataclasses.replace(self, cp_k=min(self.cp_k, 1681), sweep_seeds=min(self.sweep_seeds, 5), sweep_deltas=2,
                                   sweep_max_steps=40, perturbation="force", ppo_num_envs=32, ppo_rollout_len=16,
                                   ppo_iters=1, repeats=2, quick=False)


def _ints(s: str) -> list[int]:
    return [int(x) for x in s.split(",") if x.strip()]


def best_time(fn, repeats: int) -> float:
    """Best wall time of ``repeats`` calls of ``fn`` (compiled already), blocking on its result."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return min(times)


def _efficiency(rows: list[dict], rate: str) -> None:
    base = next((r[rate] for r in rows if r["devices"] == 1), None)
    for r in rows:
        r["efficiency"] = r[rate] / (r["devices"] * base) if base else None


def _same(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def driving_state(s, steps: int = 10):
    """A state along the victim's own trajectory (seed 0)."""
    obs, state = s.env.reset(jax.random.key(0), s.env_params)
    step = jax.jit(lambda st, o: s.env.step(jax.random.key(0), st, s.policy.act(s.victim_params, o), s.env_params)[:2])
    for _ in range(steps):
        obs, state = step(state, obs)
    return state, obs


def _cp_rows(make_cp, params, state, obs, victim_params, k, m, counts, repeats, label) -> list[dict]:
    rows, ref = [], None
    for d in counts:
        cp = make_cp(d)
        plan = jax.jit(lambda p, st, o, cp=cp: cp.plan(p, jax.random.key(0), st, o, victim_params))
        t0 = time.perf_counter()
        dec = jax.block_until_ready(plan(params, state, obs))
        compile_s = time.perf_counter() - t0
        t = best_time(lambda: plan(params, state, obs), repeats)
        ref = dec if ref is None else ref
        c, n_chunks = cp.chunking(params.predictor, victim_params, obs)
        rows.append({"devices": d, "k": k, "m": m, "chunk": c, "n_chunks": n_chunks, "seconds": t, "compile_s": compile_s,
                     "candidate_steps_per_s": k * m / t, "same_decision_as_1": _same((dec.attack, dec.plan), (ref.attack, ref.plan)),
                     "score_abs_diff_vs_1": float(abs(dec.score - ref.score))})  # DAMs agree to float rounding
        print(f"{label} K={k} M={m} on {d} device(s): {k * m / t:.3g} cand-steps/s ({t * 1e3:.1f} ms)", flush=True)
    _efficiency(rows, "candidate_steps_per_s")
    return rows


def bench_cp_learned(cfg: ScalingConfig, counts: list[int]) -> list[dict]:
    from cpjax.planners.enumerate import Enumerate

    s = zoo.build_cp_attack("driving", predictor="model", n=2, m=cfg.cp_m, perturbation="force")
    state, obs = driving_state(s)
    a = max(2, round(math.sqrt(cfg.cp_k)))
    planner = Enumerate(np.linspace(-1, 1, a, dtype=np.float32)[:, None], horizon=2)
    make_cp = lambda d: CriticalPoint(  # noqa: E731
        CPConfig(horizon_n=2, horizon_m=cfg.cp_m, memory_budget_mb=cfg.memory_budget_mb, devices=d),
        s.scheduler.predictor, s.policy, s.scheduler.divergence, planner)
    params = CPParams(delta=jnp.float32(0.05), predictor=s.predictor_params)
    return _cp_rows(make_cp, params, state, obs, s.victim_params, planner.num_candidates, cfg.cp_m, counts, cfg.repeats,
                    "learned CP")


def bench_cp_mjx(cfg: ScalingConfig, counts: list[int]) -> list[dict]:
    from cpjax.divergences import get_divergence
    from cpjax.envs import make
    from cpjax.models.dynamics import SimulatorPredictor
    from cpjax.planners.enumerate import Enumerate, sampled_actions

    env = make("hopper")
    policy, vp, _ = zoo.load_victim(zoo.resolve(None, "hopper", "victim"), env)
    ep = env.default_params
    obs, state = env.reset(jax.random.key(0), ep)
    step = jax.jit(lambda st, o: env.step(jax.random.key(0), st, policy.act(vp, o), ep)[:2])
    for _ in range(5):
        obs, state = step(state, obs)
    from cpjax.sharding import uncommitted

    state, obs = uncommitted((state, obs))  # MJX's eager reset commits its Data to device 0
    planner = Enumerate(sampled_actions(jax.random.key(1), env.action_space, cfg.mjx_k), horizon=1)
    make_cp = lambda d: CriticalPoint(  # noqa: E731
        CPConfig(horizon_n=1, horizon_m=3, memory_budget_mb=cfg.memory_budget_mb, devices=d),
        SimulatorPredictor(env), policy, get_divergence("hopper"), planner)
    params = CPParams(delta=jnp.float32(0.05), predictor=ep)
    return _cp_rows(make_cp, params, state, obs, vp, planner.num_candidates, 3, counts, cfg.repeats, "MJX CP")


def bench_sweep(cfg: ScalingConfig, counts: list[int]) -> list[dict]:
    from cpjax.divergences import default_deltas
    from cpjax.protocol.study import Seeds, Study

    s = zoo.build_cp_attack("driving", predictor="model", n=1, m=3, perturbation=cfg.perturbation)
    force = cfg.perturbation == "force"
    grid = default_deltas("driving")
    n_deltas = min(cfg.sweep_deltas or len(grid), len(grid))
    deltas = [grid[i] for i in np.linspace(0, len(grid) - 1, n_deltas).round().astype(int)]
    seeds = Seeds.split(0, cfg.sweep_seeds).test
    knob = lambda v: CPParams(delta=jnp.float32(v), predictor=s.predictor_params)  # noqa: E731
    rows, ref = [], None
    for d in counts:
        study = Study(s.env, s.env_params, s.policy, s.victim_params, s.scheduler, None if force else s.perturbation,
                      s.perturb_hyper, cfg.sweep_max_steps, force=force, devices=d)
        t0 = time.perf_counter()
        jax.block_until_ready(study.run("attack", seeds, knob(deltas[0]), 3))  # compile
        compile_s = time.perf_counter() - t0
        grid_run = lambda study=study: [study.run("attack", seeds, knob(v), 3) for v in deltas]  # noqa: E731
        t = best_time(grid_run, max(1, cfg.repeats - 1))
        ms = grid_run()
        ref = ms if ref is None else ref
        n = len(seeds) * len(deltas)
        rows.append({"devices": d, "seeds": len(seeds), "deltas": [float(v) for v in deltas], "max_steps": cfg.sweep_max_steps,
                     "perturbation": cfg.perturbation, "episodes": n, "seconds": t, "compile_s": compile_s,
                     "episodes_per_s": n / t, "same_metrics_as_1": _same(ms, ref)})
        print(f"sweep {len(seeds)} seeds x {len(deltas)} Δ on {d} device(s): {n / t:.3g} episodes/s ({t:.2f} s)", flush=True)
    _efficiency(rows, "episodes_per_s")
    return rows


def bench_ppo(cfg: ScalingConfig, counts: list[int]) -> list[dict]:
    from cpjax.agents.ppo.train import PPOConfig, make_train
    from cpjax.attacks.antagonist import AttackEnv
    from cpjax.protocol.antagonists import make_env

    env = make_env(cfg.ppo_env)
    if cfg.ppo_antagonist:
        try:
            policy, vp, _ = zoo.load_victim(zoo.resolve(None, env.name, "victim"), env)
        except (ValueError, FileNotFoundError):
            from cpjax.agents.networks import MLP, NetworkPolicy

            sp = env.action_space
            policy = NetworkPolicy(MLP((64, 64), sp.n if sp.discrete else sp.act_dim), sp)
            vp = policy.init(jax.random.key(0), env.obs_dim)
        aenv = AttackEnv(env, policy, budget_n=1, mode="force")
        env, env_params, head = aenv, aenv.make_params(vp), aenv.head()
    else:
        env_params, head = env.default_params, None
    pcfg = PPOConfig(num_envs=cfg.ppo_num_envs, rollout_len=cfg.ppo_rollout_len, iters_per_call=cfg.ppo_iters)
    rows = []
    for d in counts:
        if cfg.ppo_num_envs % d or (pcfg.steps_per_iter // pcfg.minibatches) % d:
            rows.append({"devices": d, "skipped": f"num_envs {cfg.ppo_num_envs} does not split over {d} devices"})
            continue
        tr = make_train(pcfg, env, env_params, head, devices=d)
        box = {"s": tr.init(jax.random.key(0))}
        t0 = time.perf_counter()
        box["s"] = jax.block_until_ready(tr.update(box["s"]))[0]
        compile_s = time.perf_counter() - t0

        def call(tr=tr):
            box["s"] = tr.update(box["s"])[0]
            return box["s"]

        t = best_time(call, cfg.repeats)
        frames = pcfg.steps_per_iter * cfg.ppo_iters
        rows.append({"devices": d, "env": env.name, "num_envs": cfg.ppo_num_envs, "rollout_len": cfg.ppo_rollout_len,
                     "frames": frames, "seconds": t, "compile_s": compile_s, "frames_per_s": frames / t,
                     "time_to_8M_frames_s": FRAMES_TARGET * t / frames})
        print(f"PPO {env.name} B={cfg.ppo_num_envs} on {d} device(s): {frames / t:.3g} frames/s", flush=True)
    _efficiency([r for r in rows if "frames_per_s" in r], "frames_per_s")
    return rows


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(ScalingConfig, argv).effective()
    check_results([cfg.out], cfg.overwrite)  # before any work
    n_avail = jax.device_count()
    counts = [d for d in _ints(cfg.devices) if d <= n_avail]
    if not counts:
        raise ValueError(f"none of --devices {cfg.devices} fits the {n_avail} device(s) here")
    backend = jax.default_backend()
    result = {
        "config": cfg.__dict__, "backend": backend, "device_kind": jax.devices()[0].device_kind,
        "devices": [str(dev) for dev in jax.devices()[: max(counts)]], "device_counts": counts,
        "skipped_device_counts": [d for d in _ints(cfg.devices) if d > n_avail],
        "note": ("CPU 'devices' forced with XLA_FLAGS=--xla_force_host_platform_device_count share the same "
                 "cores: no speed-up is expected; this run checks the sharded code paths and their results "
                 "(same_* fields), not scaling") if backend == "cpu" else
                "efficiency = rate(d) / (d * rate(1)); goal >= 0.8 from 1 to 2 GPUs for CP and PPO",
    }
    path = cfg.out

    def save():
        import json
        from pathlib import Path

        Path(path).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, json.dumps(json_safe(result), indent=1, allow_nan=False) + "\n")

    result["cp_learned"] = bench_cp_learned(cfg, counts)
    save()
    if cfg.mjx_k:
        result["cp_mjx"] = bench_cp_mjx(cfg, counts)
        save()
    if cfg.sweep_seeds:
        result["sweep"] = bench_sweep(cfg, counts)
        save()
    if cfg.ppo_env:
        result["ppo"] = bench_ppo(cfg, counts)
    save()
    print(f"written: {path}")
    return result


if __name__ == "__main__":
    main_guard(main)
