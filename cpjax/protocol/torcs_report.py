"""The TORCS sweep's report (:mod:`cpjax.protocol.torcs_sweep`): the crash test of CP's damage maps,
the plot of every budget, and the summary beside the paper's numbers.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.attacks.analysis import confusion
from cpjax.attacks.critical_point import CriticalPoint
from cpjax.checkpoint import atomic_write_text
from cpjax.planners.enumerate import Enumerate
from cpjax.protocol.runs import json_safe, read_json, finite_mean
from cpjax.protocol.torcs_sweep import MODELS, TorcsCPConfig, TorcsSetup, _log


# ------------------------------------------------------------------------------------ crash test
MAP_QUANTILES = (0.5, 0.75, 0.875, 0.95)


def _auc(score: np.ndarray, hit: np.ndarray) -> float | None:
    """P(score of a crash > score of a non-crash), ties counted half; None without both classes."""
    pos, neg = np.ravel(score)[np.ravel(hit)], np.ravel(score)[~np.ravel(hit)]
    if not pos.size or not neg.size:
        return None
    return float(np.mean(pos[:, None] > neg[None, :]) + 0.5 * np.mean(pos[:, None] == neg[None, :]))


def crash_test(cfg: TorcsCPConfig, out: Path, deltas: list[float], seed: int = 0) -> dict:
    """Replay test seed ``seed`` from reset for each (time, target): one forced step, then the victim.

    Returns (and writes ``crash_test.json``): the grid, the crash map ``[times, targets]``, the
    model's DAM map on the unattacked trajectory and the confusion of ``DAM > Δ`` per Δ.
    """
    setup = TorcsSetup(cfg)
    env, p, pol, vp = setup.env, setup.env_params, setup.policy, setup.victim_params
    act = jax.jit(pol.act)
    horizon = max(1, round(cfg.crash_horizon_s / (0.02 * cfg.frame_skip)))
    # the unattacked trajectory and its observations
    obs, st = env.reset(jax.random.key(seed), p)
    clean_obs, clean_crash = [obs], False
    for t in range(cfg.max_steps):
        obs, st, _, done, info = env.step(None, st, np.asarray(act(vp, obs)), p)
        clean_obs.append(obs)
        if done:
            clean_crash = bool(info["crashed"])
            break
    length = len(clean_obs) - 1
    times = np.unique(np.linspace(0, max(length - horizon - 1, 0), cfg.crash_times).round().astype(int))
    targets = np.linspace(-1.0, 1.0, cfg.crash_targets).astype(np.float32)
    # the model's DAM of each target at each time (the same candidates, scored by the learned model)
    cp = setup.scheduler
    sub = CriticalPoint(cp.cfg, cp.predictor, pol, cp.divergence, Enumerate(targets[:, None], horizon=cfg.n))
    dmap = jax.jit(jax.vmap(lambda o: sub.damage_map(setup.knob(0.0), jax.random.key(0), None, o, vp)))
    dams = np.asarray(dmap(jnp.asarray(np.stack([clean_obs[t] for t in times]))))
    path = out / ("crash_test.json" if seed == 0 else f"crash_test_seed{seed}.json")
    prev = read_json(path) if path.exists() else {}
    crash = np.asarray(prev.get("crash", np.full((len(times), len(targets)), -1)), int)
    if crash.shape != (len(times), len(targets)) or prev.get("times") != times.tolist():
        crash = np.full((len(times), len(targets)), -1)
    t0 = time.time()

    def save():
        known = crash >= 0
        res = {"seed": seed, "frame_skip": cfg.frame_skip, "horizon_steps": horizon, "clean_length": length,
               "clean_crashed": clean_crash, "times": times.tolist(), "targets": targets.tolist(),
               "crash": crash.tolist(), "dam": dams.tolist(), "done_cells": int(known.sum()),
               "crash_rate": float(crash[known].mean()) if known.any() else None, "verdicts": {}}
        if known.all():
            hit = crash.astype(bool)
            res["auc_cells"], res["auc_states"] = _auc(dams, hit), _auc(dams.max(-1), hit.any(-1))
            # the sweep's Δ values, then quantiles of this map's DAM (an oracle-ish threshold range)
            grid = [("sweep", d) for d in deltas] + [(f"map_q{q}", float(np.quantile(dams, q))) for q in MAP_QUANTILES]
            for source, d in grid:
                cells = confusion(dams > d, hit)
                states = confusion((dams > d).any(-1), hit.any(-1))
                res["verdicts"][repr(float(d))] = {"source": source, "cells": cells, "states": states}
        atomic_write_text(path, json.dumps(json_safe(res), indent=1, allow_nan=False) + "\n")
        return res

    for i, t in enumerate(times):
        for j, a in enumerate(targets):
            if crash[i, j] >= 0:
                continue
            obs, st = env.reset(jax.random.key(seed), p)
            crashed = False
            for k in range(t + 1 + horizon):
                a_k = np.array([a], np.float32) if k == t else np.asarray(act(vp, obs))
                obs, st, _, done, info = env.step(None, st, a_k, p)
                if done:
                    crashed = bool(info["crashed"]) and k >= t
                    break
            crash[i, j] = int(crashed)
        _log(f"crash test t={t}: {crash[i].tolist()} ({time.time() - t0:.0f}s)")
        save()
    res = save()
    env.close()
    return res


def pool_crash_tests(maps: list[dict], deltas: list[float], path: Path) -> dict:
    """The crash tests of several seeds as one confusion table (written to ``path``)."""
    dams = np.concatenate([np.asarray(m["dam"]) for m in maps])
    hit = np.concatenate([np.asarray(m["crash"]) for m in maps]).astype(bool)
    res = {"seeds": [m["seed"] for m in maps], "cells": int(hit.size), "crash_rate": float(hit.mean()),
           "auc_cells": _auc(dams, hit), "auc_states": _auc(dams.max(-1), hit.any(-1)), "verdicts": {}}
    grid = [("sweep", d) for d in deltas] + [(f"map_q{q}", float(np.quantile(dams, q))) for q in MAP_QUANTILES]
    for source, d in grid:
        res["verdicts"][repr(float(d))] = {"source": source, "cells": confusion(dams > d, hit),
                                           "states": confusion((dams > d).any(-1), hit.any(-1))}
    atomic_write_text(path, json.dumps(json_safe(res), indent=1, allow_nan=False) + "\n")
    return res


# ----------------------------------------------------------------------------------------- plot
def plot_budgets(results: dict[str, dict], path: Path) -> None:
    """Per run (column): the test return (top) and crashes (bottom) vs budget, the attack beside its
    matched random-timing control and the unattacked races."""
    from cpjax.plotting import finite, fmt, pyplot, save_png

    plt = pyplot()
    fig, axes = plt.subplots(2, len(results), figsize=(5.5 * len(results), 7.0), squeeze=False, sharex="col")
    for (ax, cx), (name, res) in zip(axes.T, results.items()):
        tab = res["table"]
        if not tab:
            continue
        b = [r["budget"] for r in tab]
        n_test = res["config"]["test_seeds"]
        attack = res["config"].get("attack", "cp")
        arms = (("attack", "C3", "CP (Δ tuned)" if attack == "cp" else "ST (β tuned)"), ("control", "C4", "matched random timing"))
        for arm, color, label in arms:
            ax.errorbar(b, finite([r[arm]["return_mean"] for r in tab]), yerr=finite([r[arm]["return_ci95"] for r in tab]),
                        marker="o", capsize=3, color=color, label=label)
            cx.plot(b, [r[arm]["crashed"] for r in tab], marker="o", color=color, label=label)
        ref = res["reference"]["test"]
        if np.isfinite(finite_mean(r["return"] for r in ref)):
            ax.axhline(finite_mean(r["return"] for r in ref), color="gray", ls="--", label="unattacked")
        cx.axhline(sum(r["crashed"] for r in ref), color="gray", ls="--", label="unattacked")
        for x, r in zip(b, tab):
            cx.annotate(f"p={fmt(r['p_crash'], '.2g')}", (x, r["attack"]["crashed"]), textcoords="offset points", xytext=(0, 6),
                        fontsize=7, ha="center")
        ax.set_xscale("log")
        ax.set_ylabel(f"return, {n_test} test races (95% CI)")
        ax.set_title(f"TORCS {name}: {attack.upper()} N={res['config']['n']} M={res['config']['m']}, "
                     f"{res['config']['perturbation']}, {res['episode_s']:.0f} s races", fontsize=9)
        ax.legend(fontsize=8)
        cx.set_ylim(-0.5, n_test + 0.5)
        cx.set_xticks(b, [str(x) for x in b])
        cx.set_xlabel("budget (attacked steps per race)")
        cx.set_ylabel(f"crashed / {n_test} (p: Fisher, attack > control)")
    save_png(fig, path)


PAPER = {"N": 1, "M": 3, "targets": 200, "best_delta": 0.82, "critical_moment_accuracy": 0.815,
         "st_steps": 80, "cp_steps": 1, "step_s": 0.02}


def write_summary(root: Path) -> dict:
    """The TORCS numbers in one small file (``root/summary.json``): every run's table, the crash
    tests, the models' held-out errors and the sim-to-sim ratios, beside the paper's."""
    runs = {}
    for res_path in sorted(root.glob("**/results.json")):
        res = json.loads(res_path.read_text())
        ref = res["reference"]["test"]
        runs[str(res_path.parent.relative_to(root))] = {
            "config": {k: res["config"][k] for k in ("frame_skip", "n", "m", "perturbation", "tune_seeds", "test_seeds",
                                                     "max_steps") if k in res["config"]}
                      | {"attack": res["config"].get("attack", "cp"), "discrete": res["config"].get("discrete", 0)},
            "episode_s": res["episode_s"], "grid": res["deltas"], "command": res.get("command"),
            "unattacked_test": {"return_mean": float(np.mean([r["return"] for r in ref])),
                                "crashed": int(sum(r["crashed"] for r in ref)), "seeds": len(ref)},
            "table": res["table"], "complete": res["complete"]}
    crash = {}
    for ct in sorted(root.glob("**/crash_test*.json")):
        c = json.loads(ct.read_text())
        crash[str(ct.relative_to(root))] = {k: c.get(k) for k in ("seed", "seeds", "crash_rate", "auc_cells", "auc_states",
                                                                  "cells", "done_cells")} | {
            "verdicts": {d: {"source": v.get("source"), **{k: v["cells"][k] for k in
                             ("accuracy", "base_rate", "balanced_accuracy", "precision", "recall")}}
                         for d, v in c.get("verdicts", {}).items()}}
    extra = {}
    for name in ("model_track_pos_errors.json", "sim_to_sim.json"):
        if (root / name).exists():
            d = json.loads((root / name).read_text())
            extra[name] = d if name.startswith("model") else {"straight_ratio_torcs_over": d.get("straight_ratio_torcs_over"),
                                                                "recommendations": d.get("recommendations")}
    models = {}
    for fs, path in MODELS.items():
        mpath = Path(path).with_suffix(".json")
        if mpath.exists():
            m = json.loads(mpath.read_text())
            models[f"fs{fs}"] = {k: v for k, v in m["heldout_errors"].items() if k != "mse_1_per_feature"} | {
                "transitions": m["collection"]["transitions"]}
    out = {"paper": PAPER, "runs": runs, "crash_tests": crash, "models": models, **extra}
    atomic_write_text(root / "summary.json", json.dumps(json_safe(out), indent=1, allow_nan=False) + "\n")
    return out
