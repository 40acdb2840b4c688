"""Learned model vs the simulator as the Critical Point attack's predictor, along victim trajectories.

At states along unattacked victim episodes, every candidate N-step attack is scored by the learned
model's DAM and by the oracle's (the physics itself); reported are their Spearman rank correlation,
top-1 agreement, top-k overlap, the oracle damage lost by trusting the model, and whether each
side's pick really makes the victim fall (crash test in the real env).  Then the look-ahead M is
swept (``--ms``) for the task's divergence and the reward-based one, the paper's reason for
domain-specific divergences.  The comparison itself is ``cpjax.attacks.compare``; this module loads
the checkpoints, runs it, and writes ``<out>/<env>/results.json`` (strict JSON, with the content
hashes of both checkpoints) and ``compare.png``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.attacks.analysis import trajectory_bytes, victim_trajectory
from cpjax.attacks.compare import (
    CompareConfig,
    PredictorComparison,
    StateComparison,
    make_pair,
    rank_correlation_vs_m,
    summarize,
    summarize_vs_m,
)
from cpjax.attacks.critical_point import CPConfig
from cpjax.checkpoint import atomic_write_text
from cpjax.config import flag, parse
from cpjax.envs import MUJOCO
from cpjax.plotting import pyplot, save_png, finite
from cpjax.protocol.runs import (check_horizons, check_results, device_name, file_digest, json_safe,
                                warn_nonfinite)
from cpjax.limits import check_memory
from cpjax.types import Divergence, Env, Params, Planner, Policy, Predictor, PyTree

# Per-task candidate sets (K per decision) when --action-set is left empty.
DEFAULT_ACTION_SET = {
    "inverted_pendulum": ("grid", 11),  # K = 11
    "hopper": ("grid", 5),  # K = 5^3 = 125
    "walker2d": ("vertices", 0),  # K = 2^6 = 64
    "halfcheetah": ("vertices", 0),  # K = 2^6 = 64
}


@dataclass(frozen=True)
class ComparePredictorsConfig:
    """Compare the learned model's DAM with the simulator's (oracle) DAM along victim trajectories."""

    env: str = field(default="hopper", metadata={"help": f"MuJoCo task, one of {', '.join(MUJOCO)}"})
    victim: str = field(default="", metadata={"help": "victim checkpoint (default: the shipped one)"})
    model: str = field(default="", metadata={"help": "prediction model checkpoint (default: the shipped one)"})
    n: int = field(default=1, metadata={"flag": "--horizon-n", "help": "attack steps N"})
    m: int = field(default=5, metadata={"flag": "--horizon-m", "help": "look-ahead M >= N of the main comparison"})
    ms: tuple[int, ...] = field(default=(1, 3, 5, 10), metadata={"help": "look-aheads of the M sweep (each >= N)"})
    divergence: str = field(default="default", metadata={"help": "divergence T (cpjax.divergences kind)"})
    sweep_reward: bool = field(default=True, metadata={"help": "also sweep M with the reward-based divergence"})
    action_set: Literal["", "grid", "vertices", "samples"] = field(
        default="", metadata={"help": "per-step candidates (empty: the task's default, see DEFAULT_ACTION_SET)"}
    )
    action_set_size: int = field(default=0, metadata={"help": "grid values per dim / samples (0: default)"})
    episodes: int = field(default=2, metadata={"help": "victim episodes (seeds 0..episodes-1)"})
    steps: int = field(default=1000, metadata={"help": "steps per episode"})
    stride: int = field(default=10, metadata={"help": "compare every stride-th state"})
    top_k: int = field(default=5, metadata={"help": "k of the top-k overlap"})
    crash_horizon: int = field(default=100, metadata={"help": "steps of the real-env crash test"})
    crash_all: bool = field(default=False, metadata={"help": "crash-test every candidate (random-pick base rate)"})
    batch_size: int = field(default=4, metadata={"help": "states vmapped at once (16 hung XLA on a 2-core CPU for walker2d; see the docs, known limitations)"})
    quick: bool = field(default=False, metadata={"help": "a short smoke run (1 episode, 200 steps, M in 1 3 5)"})
    out: str = field(default="runs/compare_predictors", metadata={"help": "output folder (a subfolder per env)"})
    overwrite: bool = field(default=False, metadata={"help": "replace the results of an earlier run in --out (committed ones included)"})

    def __post_init__(self):
        if self.env not in MUJOCO:
            raise ValueError(f"unknown env {self.env!r}; allowed: {', '.join(MUJOCO)}")
        check_horizons(self.n, self.m)
        if not self.ms or any(m < self.n for m in self.ms):
            raise ValueError(f"every M of --ms must be >= N={self.n}, got {self.ms}")
        if self.crash_horizon < self.n:
            raise ValueError(f"--crash-horizon ({self.crash_horizon}) must be >= N ({self.n})")
        for name in ("episodes", "steps", "stride", "top_k", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(self, name)} must be >= 1, got {getattr(self, name)}")
        if self.action_set_size < 0 or self.action_set_size == 1:
            raise ValueError(f"--action-set-size must be 0 (its default) or >= 2, got {self.action_set_size}")

    def effective(self) -> "ComparePredictorsConfig":
        """The configuration actually run (``--quick`` resolved)."""
        if not self.quick:
            return self
        return dataclasses.replace(
            self, episodes=1, steps=min(self.steps, 200), stride=max(self.stride, 10),
            ms=tuple(m for m in self.ms if m <= 5) or (self.m,), crash_horizon=min(self.crash_horizon, 50),
            quick=False,
        )


@dataclass(frozen=True)
class Setup:
    """What the comparison runs on: the env, the victim, the model, the divergences and the candidates.

    Attributes:
      divergences: ``{name: T}``; the first is the main comparison's, every one is swept over M.
      victim, model: their manifests (recorded with the results).
    """

    env: Env
    policy: Policy
    victim_params: Params
    model: Predictor
    model_params: PyTree
    divergences: dict[str, Divergence]
    planner: Planner
    victim: dict = field(default_factory=dict)
    model_manifest: dict = field(default_factory=dict)


def load_setup(cfg: ComparePredictorsConfig) -> Setup:
    """The shipped (or given) victim and model of ``cfg.env``, its divergences and its candidates."""
    from cpjax import zoo
    from cpjax.divergences import get_divergence, reward_divergence
    from cpjax.envs import make
    from cpjax.planners.enumerate import Enumerate, action_set

    env = make(cfg.env)
    vpath, mpath = zoo.resolve(cfg.victim or None, cfg.env, "victim"), zoo.resolve_model(cfg.model or None, cfg.env, cfg.victim or None)
    policy, vparams, vman = zoo.load_victim(vpath, env)
    model, mparams, mman = zoo.load_model(mpath, env)
    kind, size = (cfg.action_set, cfg.action_set_size) if cfg.action_set else DEFAULT_ACTION_SET[cfg.env]
    planner = Enumerate(action_set(env.action_space, kind, size or None), horizon=cfg.n)
    divs = {cfg.divergence: get_divergence(cfg.env, cfg.divergence)}
    if cfg.sweep_reward:
        divs["reward"] = reward_divergence(cfg.env)
    return Setup(env, policy, vparams, model, mparams, divs, planner,
                 {**vman, "path": str(vpath), "digest": file_digest(vpath)},
                 {**mman, "path": str(mpath), "digest": file_digest(mpath)})


def trajectory_states(setup: Setup, episodes: int, steps: int, stride: int) -> tuple[PyTree, Any, Any]:
    """Every stride-th state of ``episodes`` unattacked victim episodes: ``(states [S], obs [S, D], alive [S])``."""
    env = setup.env
    traj_fn = jax.jit(jax.vmap(lambda k: victim_trajectory(env, env.default_params, setup.policy,
                                                           setup.victim_params, k, steps)))
    traj = traj_fn(jax.vmap(jax.random.key)(jnp.arange(episodes)))  # leaves [E, T, ...]

    def flat(x):  # [E, T, ...] -> [E * ceil(T / stride), ...] (explicit sizes: some MJX leaves are empty)
        y = x[:, ::stride]
        return y.reshape((y.shape[0] * y.shape[1],) + y.shape[2:])

    return jax.tree.map(flat, traj.states), flat(traj.obs), flat(traj.alive)


def run_compare_predictors(cfg: ComparePredictorsConfig, setup: Setup | None = None) -> dict:
    """Run the comparison and the M sweep; write ``<out>/<env>/results.json`` and ``compare.png``.

    Args:
      cfg: the configuration (``--quick`` is resolved here).
      setup: what to run on (default: ``load_setup(cfg)``, the shipped checkpoints).
    Returns:
      the results dict written to ``results.json``.
    """
    cfg = cfg.effective()
    out = Path(cfg.out) / cfg.env
    check_results([out / "results.json", out / "compare.png"], cfg.overwrite)  # before any work
    t_start = time.time()
    setup = load_setup(cfg) if setup is None else setup
    env, planner = setup.env, setup.planner
    env_params = env.default_params
    (main_name, main_div), *_ = setup.divergences.items()
    cp_model, cp_oracle = make_pair(CPConfig(horizon_n=cfg.n, horizon_m=cfg.m), setup.model, env, setup.policy,
                                    main_div, planner)
    cmp = PredictorComparison(cp_model, cp_oracle, env, CompareConfig(
        top_k=cfg.top_k, crash_horizon=cfg.crash_horizon, crash_all=cfg.crash_all, batch_size=cfg.batch_size))

    check_memory(f"--episodes {cfg.episodes} x --steps {cfg.steps} victim states",
                 trajectory_bytes(env, env_params, cfg.steps, cfg.episodes), "lower --episodes or --steps")
    t0 = time.time()
    states, obs, alive = trajectory_states(setup, cfg.episodes, cfg.steps, cfg.stride)
    t_traj = time.time() - t0
    t0 = time.time()
    res = jax.device_get(jax.jit(cmp.along)(setup.model_params, env_params, env_params, setup.victim_params,
                                            states, obs))
    t_cmp = time.time() - t0
    alive = np.asarray(alive)
    main_summary = summarize(res, alive)
    print(f"[{cfg.env}] N={cfg.n} M={cfg.m} K={planner.num_candidates}: "
          + ", ".join(f"{k}={v:.3f}" for k, v in main_summary.items() if isinstance(v, float)), flush=True)

    t0 = time.time()
    per_div = rank_correlation_vs_m(cp_model, env, cfg.ms, setup.divergences, setup.model_params, env_params,
                                    setup.victim_params, states, obs, top_k=cfg.top_k, batch_size=cfg.batch_size)
    sweeps = {name: summarize_vs_m(per_m, alive) for name, per_m in per_div.items()}
    for name, rows in sweeps.items():
        for r in rows:
            print(f"  T={name} M={r['m']}: " + ", ".join(
                f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items() if k != "m"), flush=True)
    t_sweep = time.time() - t0

    kind, size = (cfg.action_set, cfg.action_set_size) if cfg.action_set else DEFAULT_ACTION_SET.get(cfg.env, ("", 0))
    result = {
        "config": dataclasses.asdict(cfg),
        "action_set": {"kind": kind, "size": size, "num_candidates": planner.num_candidates},
        "divergence": main_name,
        "victim": setup.victim, "model": setup.model_manifest,
        "comparison": main_summary,
        "m_sweep": sweeps,
        "per_state": {
            "spearman": np.asarray(res.spearman).tolist(), "top1": np.asarray(res.top1).tolist(),
            "crash_model": np.asarray(res.crash_model).tolist(), "crash_oracle": np.asarray(res.crash_oracle).tolist(),
            "alive": alive.tolist(),
        },
        "timing_s": {"trajectories": t_traj, "comparison_with_compile": t_cmp, "m_sweep_with_compile": t_sweep,
                     "total": time.time() - t_start},
        "device": device_name(),
    }
    warn_nonfinite(result, f"compare-predictors ({cfg.env})")
    result = json_safe(result)
    atomic_write_text(out / "results.json", json.dumps(result, indent=1, default=float, allow_nan=False) + "\n")
    plot(res, alive, sweeps, cfg, planner.num_candidates, out / "compare.png")
    return result


def plot(res: StateComparison, alive: np.ndarray, sweeps: dict, cfg: ComparePredictorsConfig, k: int,
         path: Path) -> None:
    """Left: model DAM vs oracle DAM over every (state, candidate); right: rank correlation vs M."""
    plt = pyplot()
    dm, do = finite(np.asarray(res.dam_model)[alive].ravel()), finite(np.asarray(res.dam_oracle)[alive].ravel())
    if dm.size > 20000:  # keep the figure light
        idx = np.random.default_rng(0).choice(dm.size, 20000, replace=False)
        dm, do = dm[idx], do[idx]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.3))
    a1.scatter(do, dm, s=4, alpha=0.3)
    hi = float(max(np.nanmax(do, initial=0.0), np.nanmax(dm, initial=0.0))) or 1.0
    a1.plot([0, hi], [0, hi], color="gray", ls="--", lw=1, label="y = x")
    a1.set_xlabel("oracle DAM (simulator)")
    a1.set_ylabel("model DAM (learned)")
    a1.set_title(f"{cfg.env}: N={cfg.n}, M={cfg.m}, K={k}")
    a1.legend(fontsize=8)
    for name, rows in sweeps.items():
        ms = [r["m"] for r in rows]
        sp = finite([r["spearman_mean"] for r in rows])
        undefined = " (undefined: T constant)" if np.all(np.isnan(sp)) else ""
        a2.plot(ms, sp, marker="o", label=f"Spearman, T={name}{undefined}")
        a2.plot(ms, finite([r["top1_tied"] for r in rows]), marker="s", ls=":",
                label=f"top-1 (ties ok), T={name}")
    a2.set_xlabel("look-ahead M")
    a2.set_ylabel("model vs oracle agreement")
    a2.set_ylim(-1.05, 1.05)
    a2.axhline(0, color="gray", lw=0.5)
    a2.legend(fontsize=8)
    a2.set_title("rank correlation of DAM vs M")
    save_png(fig, path)


def compare_predictors_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax compare-predictors`` command."""
    cfg = parse(ComparePredictorsConfig, argv)
    result = run_compare_predictors(cfg)
    print(f"written: {Path(cfg.out) / cfg.env}/results.json, compare.png")
    return result
