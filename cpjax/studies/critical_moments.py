"""How accurately does CP's predictor spot critical moments?  (The paper reports 81.5 % on TORCS.)

Along unattacked trajectories of the victim, for every state and every 1-step attack candidate,
"the predictor's DAM > Δ" is compared with "forcing that action in the real environment, then
letting the victim drive, crashes it" (``cpjax.attacks.analysis``).  Under the protocol: Δ is chosen
on tuning trajectories (best balanced accuracy) and every figure is reported on disjoint test
trajectories, beside the base rate (the accuracy of always answering the majority class), for the
learned model and for the simulator as predictor.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from cpjax import zoo
from cpjax.attacks.analysis import critical_moment_accuracy, damage_and_crash_maps, trajectory_bytes, victim_trajectory
from cpjax.attacks.critical_point import CPParams
from cpjax.checkpoint import atomic_write_text
from cpjax.config import flag, parse
from cpjax.limits import check_memory
from cpjax.plotting import finite, fmt, pyplot, save_png
from cpjax.protocol.study import Seeds
from cpjax.protocol.runs import check_results, device_name, json_safe, warn_nonfinite

PREDICTORS = ("model", "sim")


@dataclass(frozen=True)
class CriticalMomentsConfig:
    """Critical-moment accuracy of the CP predictors against the real environment."""

    env: str = field(default="driving", metadata={"help": "environment"})
    predictors: tuple[str, ...] = field(default=PREDICTORS, metadata={"help": "any of model, sim"})
    m: int = field(default=3, metadata={"flag": "--horizon-m", "help": "look-ahead M"})
    deltas: tuple[float, ...] = field(default=(0.01, 0.02, 0.04, 0.05, 0.06, 0.07, 0.08, 0.1, 0.15, 0.2),
                                      metadata={"help": "Δ values"})
    tune_seeds: int = field(default=2, metadata={"help": "tuning trajectories (Δ is chosen on these)"})
    test_seeds: int = field(default=4, metadata={"help": "test trajectories (reported)"})
    steps: int = field(default=400, metadata={"help": "steps per trajectory"})
    stride: int = field(default=2, metadata={"help": "evaluate every stride-th state"})
    action_set_size: int = field(default=201, metadata={"help": "steering candidates in [-1, 1]"})
    horizon: int = field(default=30, metadata={"help": "steps the real env runs after the attack"})
    out: str = field(default="runs/critical_moments", metadata={"help": "output folder (a subfolder per env)"})
    overwrite: bool = field(default=False, metadata={"help": "replace the results of an earlier run in --out (committed ones included)"})
    progress: bool = field(default=True, metadata={"help": "show a progress bar"})

    def __post_init__(self):
        bad = [p for p in self.predictors if p not in PREDICTORS]
        if bad or not self.predictors:
            raise ValueError(f"unknown predictors {bad or '(none)'}; allowed: {', '.join(PREDICTORS)}")
        for name in ("m", "tune_seeds", "test_seeds", "steps", "stride", "horizon"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(self, name)} must be >= 1, got {getattr(self, name)}")
        if self.action_set_size < 2:
            raise ValueError(f"--action-set-size must be >= 2, got {self.action_set_size}")
        if not self.deltas or any(not d >= 0 for d in self.deltas):
            raise ValueError(f"--deltas must be >= 0 (and at least one), got {self.deltas}")


def _maps(cfg: CriticalMomentsConfig, predictor: str, seeds, bar) -> tuple[np.ndarray, ...]:
    s = zoo.build_cp_attack(cfg.env, predictor=predictor, m=cfg.m, action_set_size=cfg.action_set_size,
                            perturbation="force")
    check_memory(f"--steps {cfg.steps} victim states", trajectory_bytes(s.env, s.env_params, cfg.steps),
                 "lower --steps")
    params = CPParams(delta=jnp.float32(0.0), predictor=s.predictor_params)
    maps = jax.jit(lambda p, t: damage_and_crash_maps(s.scheduler, p, s.env, s.env_params, s.victim_params, t, cfg.horizon))
    dams, crashes, alives = [], [], []
    for seed in seeds:
        traj = victim_trajectory(s.env, s.env_params, s.policy, s.victim_params, jax.random.key(seed), cfg.steps)
        traj = jax.tree.map(lambda x: x[:: cfg.stride], traj)
        d, c = maps(params, traj)
        dams.append(np.asarray(d)); crashes.append(np.asarray(c)); alives.append(np.asarray(traj.alive))
        bar.update(1)
    return np.stack(dams), np.stack(crashes), np.stack(alives)


def run_critical_moments(cfg: CriticalMomentsConfig) -> dict:
    out = Path(cfg.out) / cfg.env
    check_results([out / "results.json", *(out / f"heatmaps_{p}.png" for p in cfg.predictors)],
                  cfg.overwrite)  # before any work
    seeds = Seeds.split(cfg.tune_seeds, cfg.test_seeds)
    bar = tqdm(total=len(cfg.predictors) * (len(seeds.tune) + len(seeds.test)), desc="trajectories",
               disable=not cfg.progress)
    per = {}
    for predictor in cfg.predictors:
        dt, ct, at = _maps(cfg, predictor, seeds.tune, bar)
        dx, cx, ax = _maps(cfg, predictor, seeds.test, bar)
        flat = lambda a: a.reshape((-1,) + a.shape[2:])  # noqa: E731
        tuning = [critical_moment_accuracy(flat(dt), flat(ct), flat(at), d) for d in cfg.deltas]
        chosen = max(tuning, key=lambda r: r["cells"]["balanced_accuracy"])["delta"]
        test = critical_moment_accuracy(flat(dx), flat(cx), flat(ax), chosen)
        dams = np.concatenate([dt[at], dx[ax]])  # every alive state's DAM: a NaN or inf is no "DAM > Δ", so flag it
        per[predictor] = {"chosen_delta": chosen, "tuning": tuning, "test": test,
                          "test_states": int(ax.sum()), "crash_cell_rate": float(cx[ax].mean()),
                          "dam_max": float(np.max(dams)) if dams.size else None,  # NaN or inf: null, and warned
                          "dam_nonfinite_cells": int((~np.isfinite(dams)).sum())}
        _plot(dx[0], cx[0], ax[0], chosen, cfg, predictor, out / f"heatmaps_{predictor}.png")
    bar.close()
    result = {"config": dataclasses.asdict(cfg), "seeds": dataclasses.asdict(seeds), "candidates": cfg.action_set_size,
              "predictors": per, "paper_accuracy": 0.815, "device": device_name()}
    warn_nonfinite(result, f"critical-moments ({cfg.env})")
    result = json_safe(result)  # strict JSON: no Infinity / NaN
    atomic_write_text(out / "results.json", json.dumps(result, indent=1, allow_nan=False) + "\n")
    return result


def _plot(dam, crash, alive, delta, cfg, predictor, path):
    """Left: the predicted DAM of every (step, forced steering) cell with the tuned Δ contour;
    right: the crash test of the same cells in two colours (legend: what each means and how many),
    with the same contour, so predicted and true critical cells can be compared directly."""
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    plt = pyplot()
    dam = finite(dam)  # a NaN or inf DAM: a blank cell, outside the contour
    n = int(alive.sum())
    fig, ax = plt.subplots(1, 2, figsize=(11.5, 3.9), sharey=True)
    ext = [0, n * cfg.stride, -1, 1]
    steps, targets = np.linspace(0, n * cfg.stride, n), np.linspace(-1, 1, dam.shape[1])
    im = ax[0].imshow(dam[:n].T, aspect="auto", origin="lower", extent=ext, cmap="viridis")
    ax[0].contour(steps, targets, dam[:n].T, levels=[delta], colors="w", linewidths=0.8)
    fig.colorbar(im, ax=ax[0], label="predicted DAM")
    ax[0].set_title(f"predicted DAM ({predictor}, M={cfg.m}); white: Δ={delta} (tuned)", fontsize=9)
    safe, crashed = "#1a9850", "#d73027"
    ax[1].imshow(crash[:n].T.astype(float), aspect="auto", origin="lower", extent=ext, interpolation="nearest",
                 cmap=ListedColormap([safe, crashed]), norm=BoundaryNorm([-0.5, 0.5, 1.5], 2))
    ax[1].contour(steps, targets, dam[:n].T, levels=[delta], colors="k", linewidths=0.6)
    rate = float(crash[:n].mean()) if n else 0.0
    ax[1].legend(handles=[Patch(color=crashed, label=f"crashes within {cfg.horizon} steps ({100 * rate:.1f} % of cells)"),
                          Patch(color=safe, label="no crash"),
                          Line2D([], [], color="k", lw=0.8, label=f"predicted DAM = Δ ({delta})")],
                 fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    ax[1].set_title(f"crash test in the real env ({cfg.horizon} steps after the forced step)", fontsize=9)
    for a in ax:
        a.set_xlabel("step of the first test trajectory")
    ax[0].set_ylabel("forced steering a'")
    save_png(fig, path, dpi=110)


def critical_moments_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax critical-moments`` command."""
    cfg = parse(CriticalMomentsConfig, argv)
    result = run_critical_moments(cfg)
    for p, r in result["predictors"].items():
        for level in ("cells", "states"):
            t = r["test"][level]
            print(f"{p:>5} {level:>6} (Δ={r['chosen_delta']}): accuracy {fmt(t['accuracy'], '.3f')} (base rate "
                  f"{fmt(t['base_rate'], '.3f')}), balanced {fmt(t['balanced_accuracy'], '.3f')}, precision "
                  f"{fmt(t['precision'], '.3f')}, recall {fmt(t['recall'], '.3f')}")
    print(f"written: {cfg.out}/{cfg.env}/results.json")
    return result

