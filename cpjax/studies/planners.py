"""Planner comparison: the best DAM each planner finds against the compute it spends.

For each env (the shipped victim and learned model; the driving env also with the simulator as the
predictor) and each attack length N, every planner in ``planner_grid`` plans at a few states of the
victim's own trajectory (every ``stride``-th step of seed ``seed``).  Reported per planner and budget:
K (sequences scored), candidate-steps (K * M forward predictor steps; the gradient planner also
runs ``restarts * steps`` backward passes, reported apart), the best DAM per state, its wall time per
decision after compilation, and the ratio to the *reference*: the finest enumeration that is
feasible, i.e. the exact optimum over that grid (a continuous planner may exceed it).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cpjax import zoo
from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint
from cpjax.checkpoint import atomic_write_text
from cpjax.config import flag, parse
from cpjax.planners.cem import CEM
from cpjax.planners.enumerate import Enumerate, RandomShooting, grid_actions, steering_grid
from cpjax.planners.gradient import GradientPlanner
from cpjax.protocol.runs import check_results, json_safe, warn_nonfinite

# (env, predictor) -> {N: enumeration grid sizes per action dimension, the last one the reference}
ENUM_GRIDS = {
    ("driving", "model"): {1: (2, 21, 201), 2: (2, 21, 201), 5: (2, 5, 11)},
    ("driving", "sim"): {1: (2, 201), 2: (2, 21)},
    ("hopper", "model"): {1: (2, 5, 11), 2: (2, 5), 3: (2, 3)},
    ("hopper", "sim"): {1: (2, 5), 2: (2, 3)},  # MJX fork: not in the CPU default (slow to compile)
}
# reverse mode cannot differentiate MJX (its constraint solver is a while_loop): forward mode there
GRAD_MODE = {("hopper", "sim"): "forward"}
MAX_REPEATS = 100  # timed calls per planner (the best is reported)
MAX_TRAJECTORY_STEPS = 100_000  # states x stride: the victim's trajectory, one jitted step at a time


@dataclass(frozen=True)
class ComparePlannersConfig:
    """Best DAM vs compute for Enumerate, RandomShooting, CEM and the gradient planner."""

    cases: str = field(default="driving:model,driving:sim,hopper:model", metadata={"help": "env:predictor list"})
    states: int = field(default=3, metadata={"help": "states of the victim's trajectory"})
    stride: int = field(default=15, metadata={"help": "steps between the states (the first at stride)"})
    m: int = field(default=3, metadata={"flag": "--horizon-m", "help": "look-ahead M (raised to N where N > M)"})
    seed: int = field(default=0, metadata={"help": "episode seed of the victim's trajectory"})
    scale: int = field(default=1, metadata={"help": "multiplies every iterative planner's budget"})
    repeats: int = field(default=2, metadata={"help": "timed calls per planner (best reported)"})
    progress: bool = field(default=True, metadata={"help": "a progress bar over the planners"})
    out: str = field(default="runs/planners/compare_planners_cpu.json",
                     metadata={"help": "output JSON (the committed one: results/planners/compare_planners_cpu.json)"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing --out (the committed one included)"})

    def __post_init__(self):
        for c in self.cases.split(","):
            env, _, pred = c.partition(":")
            if (env, pred) not in ENUM_GRIDS:
                raise ValueError(f"unknown case {c!r}; allowed: {', '.join(f'{e}:{p}' for e, p in ENUM_GRIDS)}")
        for name in ("states", "stride", "m", "scale", "repeats"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(self, name)} must be >= 1, got {getattr(self, name)}")
        if 512 * self.scale > zoo.MAX_SEQUENCES:  # the largest budget: random shooting's 512 x scale candidates
            raise ValueError(f"--scale {self.scale} asks random shooting for {512 * self.scale} candidate sequences per "
                             f"decision, over the limit of {zoo.MAX_SEQUENCES:.0e}; allowed: at most "
                             f"{zoo.MAX_SEQUENCES // 512}")
        if self.repeats > MAX_REPEATS:
            raise ValueError(f"--repeats {self.repeats} timed calls per planner; allowed: at most {MAX_REPEATS}")
        if self.states * self.stride > MAX_TRAJECTORY_STEPS:
            raise ValueError(f"--states {self.states} x --stride {self.stride} steps of the victim's trajectory; allowed: "
                             f"at most {MAX_TRAJECTORY_STEPS} (the shipped episodes are at most 1000 steps)")


def planner_grid(space, n: int, grids: tuple[int, ...], scale: int = 1, grad: str = "reverse") -> list[tuple[str, object]]:
    """(label, planner) pairs: enumerations over ``grids``, then RS, CEM and gradient at two budgets each."""
    out = []
    for a in grids:
        acts = steering_grid(2.0 / (a - 1)) if space.act_dim == 1 and a > 2 else grid_actions(space, a)
        out.append((f"enumerate {a}^{space.act_dim * n}", Enumerate(acts, n)))
    for k in (64 * scale, 512 * scale):
        out.append((f"random {k}", RandomShooting(space, n, k)))
    for pop, it in ((32 * scale, 4), (64 * scale, 8)):
        out.append((f"cem {pop}x{it}", CEM(space, n, population=pop, elites=max(2, pop // 8), iterations=it)))
    for r, st in ((4 * scale, 16), (8 * scale, 32)):
        out.append((f"gradient {r}x{st}", GradientPlanner(space, n, restarts=r, steps=st, grad=grad)))
    return out


def trajectory_states(s, states: int, stride: int, seed: int):
    """``states`` (env_state, obs) pairs of the victim's own episode, every ``stride`` steps."""
    obs, state = s.env.reset(jax.random.key(seed), s.env_params)
    step = jax.jit(lambda st, o: s.env.step(jax.random.key(0), st, s.policy.act(s.victim_params, o), s.env_params)[:2])
    out = []
    for _ in range(states):
        for _ in range(stride):
            obs, state = step(state, obs)
        out.append((state, obs))
    return jax.tree.map(lambda *x: jnp.stack(x), *[st for st, _ in out]), jnp.stack([o for _, o in out])


def compare_case(cfg: ComparePlannersConfig, env_name: str, predictor: str, bar=None) -> list[dict]:
    """Every planner at every N of one (env, predictor) case; ``bar`` (tqdm) advances per planner."""
    s = zoo.build_cp_attack(env_name, predictor=predictor, n=1, m=cfg.m, perturbation="force")
    base = s.scheduler
    states, obs = trajectory_states(s, cfg.states, cfg.stride, cfg.seed)
    params = CPParams(delta=jnp.float32(0.0), predictor=s.predictor_params)
    rows = []
    for n, grids in ENUM_GRIDS[(env_name, predictor)].items():
        m = max(cfg.m, n)
        case_rows = []
        grad = GRAD_MODE.get((env_name, predictor), "reverse")
        for label, planner in planner_grid(s.env.action_space, n, grids, cfg.scale, grad):
            cp = CriticalPoint(CPConfig(horizon_n=n, horizon_m=m), base.predictor, base.policy, base.divergence, planner)
            keys = jax.random.split(jax.random.key(cfg.seed + 1), cfg.states)
            f = jax.jit(jax.vmap(lambda st, o, k, cp=cp: cp.plan(params, k, st, o, s.victim_params).score))
            t0 = time.perf_counter()
            dams = np.asarray(jax.block_until_ready(f(states, obs, keys)))
            compile_s = time.perf_counter() - t0
            times = []
            for _ in range(cfg.repeats):
                t0 = time.perf_counter()
                jax.block_until_ready(f(states, obs, keys))
                times.append(time.perf_counter() - t0)
            k = planner.num_candidates
            backward = planner.restarts * planner.steps * m if isinstance(planner, GradientPlanner) else 0
            row = {"env": env_name, "predictor": predictor, "n": n, "m": m, "planner": label, "k": k,
                   "candidate_steps": k * m, "backward_steps": backward, "best_dam": dams.tolist(),
                   "seconds_per_decision": min(times) / cfg.states, "compile_s": compile_s}
            case_rows.append(row)
            line = (f"{env_name}/{predictor} N={n} {label:>18s}: K={k:>7d} DAM {np.round(dams, 4)} "
                    f"{row['seconds_per_decision'] * 1e3:.1f} ms")
            if bar is None:
                print(line, flush=True)
            else:
                bar.write(line)
                bar.update(1)
        ref = next(r for r in reversed(case_rows) if r["planner"].startswith("enumerate"))
        for r in case_rows:
            r["reference"] = ref["planner"]
            r["ratio_to_reference"] = (np.asarray(r["best_dam"]) / np.maximum(np.asarray(ref["best_dam"]), 1e-12)).tolist()
            r["ratio_mean"] = float(np.mean(r["ratio_to_reference"]))
        rows += case_rows
    return rows


def gradient_check(env_name: str, predictor: str, n: int = 2, m: int = 3, seed: int = 0, eps: float = 1e-3,
                   mode: str = "reverse") -> dict:
    """Is the DAM's gradient usable? ``jax.grad`` (or ``jax.jacfwd``) against central finite
    differences at one state."""
    s = zoo.build_cp_attack(env_name, predictor=predictor, n=n, m=m, perturbation="force")
    cp = CriticalPoint(CPConfig(horizon_n=n, horizon_m=m), s.scheduler.predictor, s.policy, s.scheduler.divergence,
                       GradientPlanner(s.env.action_space, n))
    states, obs = trajectory_states(s, 1, 15, seed)
    state, o = jax.tree.map(lambda x: x[0], states), obs[0]
    pp = s.predictor_params
    z0 = cp.predictor.init(pp, state, o)
    f = cp.objective(pp, s.victim_params, z0, cp.baseline_divergence(pp, s.victim_params, z0))
    x = jax.random.uniform(jax.random.key(seed), (n, s.env.action_space.act_dim), minval=-0.8, maxval=0.8)
    g = np.asarray(jax.jit(jax.grad(f) if mode == "reverse" else jax.jacfwd(f))(x)).ravel()
    fj = jax.jit(f)
    fd = np.array([(float(fj(x.ravel().at[i].add(eps).reshape(x.shape))) - float(fj(x.ravel().at[i].add(-eps).reshape(x.shape)))) / (2 * eps)
                   for i in range(x.size)])
    err = float(np.linalg.norm(g - fd) / max(np.linalg.norm(fd), 1e-12))
    return {"env": env_name, "predictor": predictor, "n": n, "m": m, "mode": mode, "grad": g.tolist(), "finite_difference": fd.tolist(),
            "relative_error": err, "finite": bool(np.all(np.isfinite(g)))}


def run_comparison(cfg: ComparePlannersConfig) -> dict:
    dev = jax.devices()[0]
    result = {"device": {"kind": dev.device_kind, "platform": dev.platform}, "config": cfg.__dict__, "rows": [], "gradient_checks": []}
    from tqdm.auto import tqdm

    cases = [c.partition(":")[::2] for c in cfg.cases.split(",")]
    total = sum(len(planner_grid(make_space(e), n, g, cfg.scale)) for e, p in cases for n, g in ENUM_GRIDS[(e, p)].items())
    bar = tqdm(total=total, desc="planners", disable=not cfg.progress)
    for c, (env_name, predictor) in zip(cfg.cases.split(","), cases):
        result["rows"] += compare_case(cfg, env_name, predictor, bar)
        result["gradient_checks"].append(gradient_check(env_name, predictor, seed=cfg.seed,
                                                        mode=GRAD_MODE.get((env_name, predictor), "reverse")))
        print(f"gradient check {c}: relative error {result['gradient_checks'][-1]['relative_error']:.3g}", flush=True)
    bar.close()
    return result


def make_space(env_name: str):
    """The env's action space (the planner grid's size depends on it only)."""
    from cpjax.envs import make

    return make(env_name).action_space


def summary_lines(result: dict) -> list[str]:
    """One line per (case, N, planner): K, candidate-steps, mean ratio to the reference, ms/decision."""
    lines = []
    for r in result["rows"]:
        lines.append(f"{r['env']}/{r['predictor']} N={r['n']} M={r['m']} {r['planner']:>18s} K={r['k']:>7d} "
                     f"cand-steps={r['candidate_steps']:>8d} DAM/ref={r['ratio_mean']:.3f} "
                     f"{r['seconds_per_decision'] * 1e3:8.2f} ms")
    return lines


def compare_planners_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax compare-planners`` command: run, print one line per planner, write ``--out``."""
    cfg = parse(ComparePlannersConfig, argv)
    check_results([cfg.out], cfg.overwrite)  # before any work
    result = run_comparison(cfg)
    warn_nonfinite(result["rows"], "compare-planners")
    for line in summary_lines(result):
        print(line)
    atomic_write_text(cfg.out, json.dumps(json_safe(result), indent=1, default=float, allow_nan=False))
    print(f"written: {cfg.out}")
    return result
