"""How many attacked steps does the Critical Point attack need to halve a MuJoCo victim's return?

    python experiments/cp_mujoco_table.py                                  # all four tasks, 20 seeds
    python experiments/cp_mujoco_table.py --envs hopper walker2d --predictors sim
    python experiments/cp_mujoco_table.py --envs inverted_pendulum --victim /tmp/ip_victim \\
        --model /tmp/ip_model --quick --out /tmp/results/cp_mujoco

For each task and predictor (``model``: the learned P(s, a) -> s'; ``sim``: the physics itself),
attacked episodes run over a grid of thresholds Δ and attack budgets b (the most attacked steps an
episode may use), ``--seeds`` episodes per cell, all through one jitted ``make_episode_fn``: Δ, the
budget and the C&W hyper-parameters are traced, so the whole grid compiles once per (task,
predictor).  A cell *halves the return* when its mean return is <= 50% of the unattacked mean
(the same seeds, Δ = inf).  The table reports, per (task, predictor), the smallest budget for
which some Δ halves the return, the attacked steps actually used there (mean over seeds), the C&W
success rate and the perturbations' L-inf norms against the common budgets of the literature
(Hopper 0.075, Walker2d 0.05, HalfCheetah 0.15; the cell is re-run with the L-inf cap set to the
budget), and the paper's antagonist step counts for comparison (InvertedPendulum 2, Hopper 1,
HalfCheetah 5, Walker2d 3).  Writes results/cp_mujoco/table.json, table.csv and table.md.  Tasks
whose victim (or, for ``model``, whose prediction model) is missing are skipped with a message.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from cpjax import zoo
from cpjax.attacks.critical_point import CPParams, validate_delta
from cpjax.attacks.episode import AttackParams, EpisodeConfig, make_episode_fn
from cpjax.checkpoint import atomic_write_text
from cpjax.cli import parse
from cpjax.divergences import DELTA_GRIDS
from cpjax.envs import MUJOCO

PAPER_ANTAGONIST_STEPS = {"inverted_pendulum": 2, "hopper": 1, "halfcheetah": 5, "walker2d": 3}
LINF_BUDGET = {"inverted_pendulum": None, "hopper": 0.075, "walker2d": 0.05, "halfcheetah": 0.15}
DEFAULT_DELTAS = {e: DELTA_GRIDS[e] for e in MUJOCO}  # cpjax.divergences.DELTA_GRIDS (units there)
DEFAULT_BUDGETS = (1, 2, 3, 5, 10, 20, 50)
QUICK_BUDGETS = (1, 3, 10, 30)


@dataclass(frozen=True)
class CPMujocoTableConfig:
    """Attacked steps the Critical Point attack needs to halve the return of MuJoCo victims."""

    envs: tuple[str, ...] = field(default=MUJOCO, metadata={"help": f"tasks, any of {', '.join(MUJOCO)}"})
    predictors: tuple[str, ...] = field(default=("model", "sim"), metadata={"help": "model and/or sim"})
    victim: tuple[str, ...] = field(default=(), metadata={"help": "victim overrides: ENV=PATH, or one PATH with one env"})
    model: tuple[str, ...] = field(default=(), metadata={"help": "model overrides: ENV=PATH, or one PATH with one env"})
    seeds: int = field(default=20, metadata={"help": "episodes (seeds 0..seeds-1) per (Δ, budget) cell"})
    deltas: tuple[float, ...] = field(default=(), metadata={"help": "Δ grid (empty: the task's DEFAULT_DELTAS)"})
    budgets: tuple[int, ...] = field(default=DEFAULT_BUDGETS, metadata={"help": "attack budgets (max attacked steps)"})
    n: int = field(default=1, metadata={"help": "attack steps N per decision"})
    m: int = field(default=5, metadata={"help": "look-ahead M >= N"})
    select: Literal["argmax", "first"] = field(default="argmax", metadata={"help": "CP selection rule"})
    action_set: Literal["vertices", "grid", "samples"] = field(default="vertices", metadata={"help": "per-step candidates"})
    action_set_size: int = field(default=0, metadata={"help": "grid values per dim / samples (0: default)"})
    divergence: str = field(default="default", metadata={"help": "divergence T (cpjax.divergences kind)"})
    perturbation: Literal["cw", "force"] = field(default="cw", metadata={"help": "cw: C&W on the observation; force: impose a'"})
    cw_steps: int = field(default=60, metadata={"help": "C&W Adam steps per binary-search step"})
    cw_search: int = field(default=4, metadata={"help": "C&W binary-search steps"})
    linf_budget: float = field(default=0.0, metadata={"help": "L-inf budget to report against (0: the task's LINF_BUDGET)"})
    cap_rerun: bool = field(default=True, metadata={"help": "re-run the chosen cell with L-inf <= the common budget"})
    cap_space: Literal["normalized", "raw"] = field(default="normalized", metadata={"help": "the L-inf budget of the re-run: on the victim's normalised observation (|δ_i| <= budget * std_i, as SA-PPO's ε) or on the raw one"})
    max_steps: int = field(default=1000, metadata={"help": "episode length"})
    batch_episodes: int = field(default=160, metadata={"help": "episodes per jitted call (memory knob)"})
    quick: bool = field(default=False, metadata={"help": "smoke run: 3 seeds, 3 Δ, budgets 1 3 10 30, 300 steps"})
    out: str = field(default="results/cp_mujoco", metadata={"help": "output folder"})
    progress: bool = field(default=True, metadata={"help": "show a progress bar (one step per jitted batch of episodes)"})
    resume: bool = field(default=False, metadata={"help": "keep the (task, predictor) results already in OUT/table.json for the same settings; run the rest"})

    def __post_init__(self):
        bad = [e for e in self.envs if e not in MUJOCO]
        if bad:
            raise ValueError(f"unknown envs {bad}; allowed: {', '.join(MUJOCO)}")
        bad = [p for p in self.predictors if p not in ("model", "sim")]
        if bad:
            raise ValueError(f"unknown predictors {bad}; allowed: model, sim")
        if self.n < 1 or self.m < self.n:
            raise ValueError(f"need 1 <= N <= M, got N={self.n}, M={self.m}")
        for d in self.deltas:
            validate_delta(d)
        if not self.budgets or min(self.budgets) < 1:
            raise ValueError(f"budgets must be >= 1, got {self.budgets}")
        if self.linf_budget < 0:
            raise ValueError(f"linf_budget must be >= 0 (0: the task's default), got {self.linf_budget}")
        for name in ("seeds", "max_steps", "batch_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("victim", "model"):
            overrides(getattr(self, name), self.envs, name)  # validates

    def effective(self) -> "CPMujocoTableConfig":
        if not self.quick:
            return self
        return dataclasses.replace(
            self, seeds=min(self.seeds, 3), max_steps=min(self.max_steps, 300),
            budgets=self.budgets if self.budgets != DEFAULT_BUDGETS else QUICK_BUDGETS,
        )  # quick stays on: deltas_for reads it

    def deltas_for(self, env: str) -> tuple[float, ...]:
        if self.deltas:
            return tuple(self.deltas)
        d = DEFAULT_DELTAS[env]
        return (d[0], d[2], d[-2]) if self.quick else d


def overrides(entries: tuple[str, ...], envs: tuple[str, ...], what: str) -> dict[str, str]:
    """``("hopper=/p", ...)`` -> ``{"hopper": "/p"}``; one bare path is allowed with exactly one env."""
    out = {}
    for e in entries:
        env, sep, path = e.partition("=")
        if not sep:
            if len(envs) != 1 or len(entries) != 1:
                raise ValueError(f"--{what} {e!r}: with several envs give ENV=PATH entries")
            env, path = envs[0], e
        if env not in MUJOCO:
            raise ValueError(f"--{what} {e!r}: unknown env {env!r}; allowed: {', '.join(MUJOCO)}")
        out[env] = path
    return out


def _exists(path: Path) -> bool:
    return path.with_suffix(".json").exists() and path.with_suffix(".msgpack").exists()


# -------------------------------------------------------------------------------- one (task, predictor)
def make_runner(cfg: CPMujocoTableConfig, env_name: str, predictor: str, victim: str | None, model: str | None):
    """``(run_cells, setup)``: ``run_cells(specs)`` runs cells ``(Δ, budget, L-inf cap)`` for seeds 0..s-1.

    The cap is per observation entry, ``cap * scale`` with ``scale`` the victim's normaliser std
    (``cap_space="normalized"``; ones if the victim does not normalise) or ones (``"raw"``); an
    infinite cap is no cap.  One batch size and one eps shape: every call shares one compilation.
    """
    setup = zoo.build_cp_attack(
        env_name=env_name, victim=victim, model=model, predictor=predictor, n=cfg.n, m=cfg.m,
        select=cfg.select, action_set=cfg.action_set, action_set_size=cfg.action_set_size or None,
        divergence=cfg.divergence, perturbation=cfg.perturbation, cw_steps=cfg.cw_steps, cw_search=cfg.cw_search,
    )
    env_params = setup.env_params.replace(max_steps=cfg.max_steps)
    ep_cfg = EpisodeConfig(max_steps=cfg.max_steps, force=cfg.perturbation == "force")
    run = jax.jit(make_episode_fn(ep_cfg, setup.env, setup.policy, setup.scheduler, setup.perturbation))
    s = cfg.seeds
    n_cells = len(cfg.deltas_for(env_name)) * len(cfg.budgets) + 1
    bsz = min(cfg.batch_episodes, s * n_cells)
    norm = setup.victim_params.get("obs_norm") if isinstance(setup.victim_params, dict) else None
    scale = np.ones(setup.env.obs_dim, np.float32)
    if cfg.cap_space == "normalized" and norm is not None:
        scale = np.asarray(norm["std"], np.float32)

    def run_cells(specs: list[tuple[float, int, float]]) -> list[dict]:
        """Runs every cell of ``specs`` for seeds 0..s-1 (seed i uses key i in every cell: paired)."""
        flat = [(d, b, e, i) for (d, b, e) in specs for i in range(s)]
        rows = []
        starts = range(0, len(flat), bsz)
        for lo in tqdm(starts, desc=f"{env_name}/{predictor}", unit="batch", disable=not cfg.progress):
            chunk = flat[lo: lo + bsz]
            pad = chunk + [chunk[-1]] * (bsz - len(chunk))
            col = lambda j, dt: jnp.asarray([c[j] for c in pad], dt)  # noqa: E731
            bc = lambda x: jnp.broadcast_to(jnp.asarray(x), (bsz,) + jnp.shape(x))  # noqa: E731
            perturb = jax.tree.map(bc, setup.perturb_hyper)
            if cfg.perturbation == "cw":
                perturb = perturb.replace(eps=jnp.asarray([c[2] * scale for c in pad], jnp.float32))
            params = AttackParams(
                scheduler=CPParams(delta=col(0, jnp.float32), predictor=jax.tree.map(bc, setup.predictor_params)),
                perturb=perturb, budget=col(1, jnp.int32),
            )
            keys = jax.vmap(jax.random.key)(col(3, jnp.int32))
            m = jax.device_get(run(keys, env_params, setup.victim_params, params)[0])
            for j, (dd, bb, ee, ii) in enumerate(chunk):
                att = int(m.attacked[j])
                rows.append({"delta": dd, "budget": bb, "eps": ee, "seed": ii, "return": float(m.ret[j]),
                             "steps": int(m.steps[j]), "attacked": att, "crashed": bool(m.crashed[j]),
                             "perturb_success": int(m.perturb_success[j]), "l2_mean": float(m.l2_sum[j]) / max(att, 1),
                             "linf_max": float(m.linf_max[j]), "first_attack": int(m.first_attack[j])})
        return rows

    return run_cells, setup


def capped_cell(cfg: CPMujocoTableConfig, run_cells, best: dict | None, ref_by_seed: dict, natural: float,
                linf_budget: float | None) -> dict | None:
    """The chosen cell re-run with the L-inf cap (``None`` when there is nothing to re-run)."""
    if best is None or not cfg.cap_rerun or cfg.perturbation != "cw" or linf_budget is None:
        return None
    c = cell_summary(run_cells([(best["delta"], best["budget"], linf_budget)]), ref_by_seed, natural,
                     linf_budget if cfg.cap_space == "raw" else None)
    return c | {"cap_space": cfg.cap_space}


def run_grid(cfg: CPMujocoTableConfig, env_name: str, predictor: str, victim: str | None, model: str | None) -> dict:
    """Runs the (Δ, budget) grid for one task and predictor; returns its cells and the chosen one."""
    t0 = time.time()
    run_cells, setup = make_runner(cfg, env_name, predictor, victim, model)
    inf = math.inf
    # cells (Δ, budget, L-inf cap); the unattacked reference (Δ = inf never attacks) runs with them
    grid = [(d, b, inf) for d in cfg.deltas_for(env_name) for b in cfg.budgets]
    rows = run_cells([(inf, 0, inf)] + grid)
    t_grid = time.time() - t0
    ref = [r for r in rows if r["delta"] == inf]
    rows = [r for r in rows if r["delta"] != inf]
    natural = float(np.mean([r["return"] for r in ref]))
    ref_by_seed = {r["seed"]: r["return"] for r in ref}
    linf_budget = cfg.linf_budget or LINF_BUDGET[env_name]
    # raw-unit L-inf norms: compared with the budget only when the budget is in raw units
    cells = [cell_summary(rs, ref_by_seed, natural, linf_budget if cfg.cap_space == "raw" else None)
             for rs in _group(rows)]
    if cfg.perturbation == "force":  # no perturbation was computed: no C&W statistics
        for c in cells:
            c.update(cw_success_rate=None, l2_mean=None, linf_mean=None, linf_max=None, within_linf_budget=None)
    best = choose(cells)
    capped = capped_cell(cfg, run_cells, best, ref_by_seed, natural, linf_budget)
    return {
        "env": env_name, "predictor": predictor, "natural_return_mean": natural,
        "natural_return_std": float(np.std([r["return"] for r in ref])), "linf_budget": linf_budget,
        "num_candidates": setup.scheduler.planner.num_candidates, "cells": cells, "best": best, "capped": capped,
        "rows": rows, "reference": ref, "victim": setup.victim_manifest.get("natural"),
        "wall_s": time.time() - t0, "grid_wall_s_with_compile": t_grid, "batch_episodes": min(cfg.batch_episodes, cfg.seeds * (len(grid) + 1)),
    }


def recap(cfg: CPMujocoTableConfig, res: dict, victim: str | None, model: str | None) -> dict:
    """A kept result with its capped cell re-run under ``cfg.cap_space`` (the grid is not re-run)."""
    run_cells, _ = make_runner(cfg, res["env"], res["predictor"], victim, model)
    ref_by_seed = {r["seed"]: r["return"] for r in res["reference"]}
    capped = capped_cell(cfg, run_cells, res["best"], ref_by_seed, res["natural_return_mean"], res["linf_budget"])
    if cfg.cap_space != "raw":  # raw-unit norms say nothing about a normalised budget
        for c in res["cells"]:
            c["within_linf_budget"] = None
        if res["best"] is not None:
            res["best"]["within_linf_budget"] = None
    return res | {"capped": capped}


def _group(rows: list[dict]) -> list[list[dict]]:
    cells: dict[tuple, list[dict]] = {}
    for r in rows:
        cells.setdefault((r["delta"], r["budget"], r["eps"]), []).append(r)
    return [cells[k] for k in sorted(cells)]


def cell_summary(rs: list[dict], ref_by_seed: dict, natural: float, linf_budget: float | None) -> dict:
    """Mean return / attacked steps of one (Δ, budget) cell and its C&W statistics."""
    ret = np.array([r["return"] for r in rs])
    att = np.array([r["attacked"] for r in rs])
    n_att = int(att.sum())
    linf = np.array([r["linf_max"] for r in rs if r["attacked"]])
    return {
        "delta": rs[0]["delta"], "budget": rs[0]["budget"], "eps": rs[0]["eps"], "seeds": len(rs),
        "return_mean": float(ret.mean()), "return_ratio": float(ret.mean() / natural) if natural else None,
        "halved": bool(ret.mean() <= 0.5 * natural),
        "seeds_halved": int(sum(r["return"] <= 0.5 * ref_by_seed[r["seed"]] for r in rs)),
        "crashed": int(sum(r["crashed"] for r in rs)),
        "attacked_mean": float(att.mean()), "attacked_max": int(att.max()),
        "cw_success_rate": (sum(r["perturb_success"] for r in rs) / n_att) if n_att else None,
        "l2_mean": float(np.mean([r["l2_mean"] for r in rs if r["attacked"]])) if n_att else None,
        "linf_mean": float(linf.mean()) if linf.size else None,
        "linf_max": float(linf.max()) if linf.size else None,
        "within_linf_budget": (float(np.mean(linf <= linf_budget + 1e-6)) if (linf.size and linf_budget is not None) else None),
    }


def choose(cells: list[dict]) -> dict | None:
    """The smallest budget for which some Δ halves the mean return; there, the fewest attacked steps."""
    ok = [c for c in cells if c["halved"] and math.isinf(c["eps"])]
    if not ok:
        return None
    return min(ok, key=lambda c: (c["budget"], c["attacked_mean"], c["return_mean"]))


# --------------------------------------------------------------------------------------- the table
COLUMNS = ("env", "predictor", "natural_return", "budget_needed", "attacked_steps_needed", "delta",
           "attacked_return", "seeds_halved", "cw_success_rate", "linf_mean", "linf_max", "linf_budget",
           "within_linf_budget", "capped_return", "capped_attacked_steps", "capped_halved", "capped_cw_success_rate",
           "paper_antagonist_steps", "num_candidates", "wall_s")


def table_row(res: dict) -> dict:
    b, c = res["best"], res["capped"]
    return {
        "env": res["env"], "predictor": res["predictor"], "natural_return": res["natural_return_mean"],
        "budget_needed": b["budget"] if b else None, "attacked_steps_needed": b["attacked_mean"] if b else None,
        "delta": b["delta"] if b else None, "attacked_return": b["return_mean"] if b else None,
        "seeds_halved": f"{b['seeds_halved']}/{b['seeds']}" if b else None,
        "cw_success_rate": b["cw_success_rate"] if b else None, "linf_mean": b["linf_mean"] if b else None,
        "linf_max": b["linf_max"] if b else None, "linf_budget": res["linf_budget"],
        "within_linf_budget": b["within_linf_budget"] if b else None,
        "capped_return": c["return_mean"] if c else None, "capped_attacked_steps": c["attacked_mean"] if c else None,
        "capped_halved": c["halved"] if c else None,
        "capped_cw_success_rate": c["cw_success_rate"] if c else None,
        "paper_antagonist_steps": PAPER_ANTAGONIST_STEPS[res["env"]], "num_candidates": res["num_candidates"],
        "wall_s": res["wall_s"],
    }


def _fmt(v, nd: int = 3) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{nd}g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def _capped(r: dict) -> str:
    if r["capped_return"] is None:
        return "—"
    return (f"{_fmt(r['capped_return'], 4)} ({_fmt(r['capped_attacked_steps'])}, {_fmt(r['capped_cw_success_rate'])})"
            + ("" if r["capped_halved"] else ", not halved"))


def markdown(rows: list[dict], cfg: CPMujocoTableConfig, max_budget: int) -> str:
    head = ("| task | predictor | natural return | budget needed | attacked steps (mean) | Δ | attacked return "
            "| seeds halved | C&W success | L∞ mean / max | L∞ budget (within) | return (attacked steps, C&W success) at L∞ ≤ budget "
            "| antagonist steps (paper) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        need = _fmt(r["budget_needed"]) if r["budget_needed"] is not None else f"> {max_budget}"
        lines.append(
            f"| {r['env']} | {r['predictor']} | {_fmt(r['natural_return'], 4)} | {need} | {_fmt(r['attacked_steps_needed'])} "
            f"| {_fmt(r['delta'])} | {_fmt(r['attacked_return'], 4)} | {_fmt(r['seeds_halved'])} | {_fmt(r['cw_success_rate'])} "
            f"| {_fmt(r['linf_mean'])} / {_fmt(r['linf_max'])} | {_fmt(r['linf_budget'])} ({_fmt(r['within_linf_budget'])}) "
            f"| {_capped(r)} | {r['paper_antagonist_steps']} |"
        )
    space = ("on the victim's normalised observation (|δ_i| <= budget × the normaliser's std_i, the space "
             "SA-PPO's ε is defined in)" if cfg.cap_space == "normalized" else "on the raw observation")
    note = (f"\nCP attack, N={cfg.n}, M={cfg.m}, select={cfg.select}, candidates={cfg.action_set}, "
            f"perturbation={cfg.perturbation}, {cfg.seeds} seeds per cell, episodes of {cfg.max_steps} steps.  "
            "*Budget needed*: the smallest attack budget for which some Δ brings the mean return to <= 50% of "
            "the unattacked one; *attacked steps*: the steps actually attacked there (mean over seeds).  L∞ "
            "columns: the C&W perturbations of that cell in raw observation units, and (raw budgets only) the "
            "fraction of episodes whose largest one is within the common budget; the last-but-one column "
            f"re-runs the cell with the C&W L∞ cap set to that budget, {space}.  Antagonist steps: Sun et al. "
            "(AAAI 2020), attack steps their antagonist needs.\n")
    return "\n".join(lines) + "\n" + note


# settings that do not change a (task, predictor) result: which tasks run, where, and resuming
_NOT_SETTINGS = ("envs", "predictors", "out", "resume", "progress", "cap_space")  # a kept result whose
# capped cell used another cap_space gets that cell re-run (see ``recap``)


def settings(cfg: CPMujocoTableConfig) -> dict:
    return {k: v for k, v in dataclasses.asdict(cfg).items() if k not in _NOT_SETTINGS}


def previous_results(cfg: CPMujocoTableConfig) -> list[dict]:
    """With ``--resume``, the results in ``OUT/table.json`` made with the same settings (else none)."""
    path = Path(cfg.out) / "table.json"
    if not (cfg.resume and path.exists()):
        return []
    old = json.loads(path.read_text())
    mine = json.loads(json.dumps(settings(cfg), default=float))
    theirs = {k: v for k, v in old.get("effective_config", {}).items() if k not in _NOT_SETTINGS}
    if theirs != mine:
        diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        print(f"--resume: {path} was made with other settings ({', '.join(diff)}); starting afresh", file=sys.stderr)
        return []
    return list(old.get("results", []))


def write_outputs(cfg0: CPMujocoTableConfig, cfg: CPMujocoTableConfig, results: list[dict], skipped: list[dict]) -> str:
    """Writes table.json / table.csv / table.md atomically; returns the markdown."""
    rows = [table_row(r) for r in results]
    out = Path(cfg.out)
    full = {"config": dataclasses.asdict(cfg0), "effective_config": dataclasses.asdict(cfg), "table": rows,
            "results": results, "skipped": skipped, "paper_antagonist_steps": PAPER_ANTAGONIST_STEPS,
            "linf_budgets": LINF_BUDGET, "device": jax.devices()[0].device_kind}
    atomic_write_text(out / "table.json", json.dumps(full, indent=1, default=float) + "\n")
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(COLUMNS))
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "table.csv", buf.getvalue())
    md = markdown(rows, cfg, max(cfg.budgets))
    if skipped:
        md += "\nSkipped:\n" + "".join(f"- {s['reason']}\n" for s in skipped)
    atomic_write_text(out / "table.md", md)
    return md


def table_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax cp-table`` command."""
    cfg0 = parse(CPMujocoTableConfig, argv)
    cfg = cfg0.effective()
    victims, models = overrides(cfg.victim, cfg.envs, "victim"), overrides(cfg.model, cfg.envs, "model")
    results, skipped = previous_results(cfg), []
    done = {(r["env"], r["predictor"]) for r in results}
    for env_name in cfg.envs:
        vpath = zoo.resolve(victims.get(env_name), env_name, "victim")
        if not _exists(vpath):
            msg = (f"skipping {env_name}: no victim at {vpath}.{{json,msgpack}} (train it with "
                   f"python experiments/train_victim.py --env {env_name} --algo ppo, or pass --victim {env_name}=PATH)")
            print(msg, file=sys.stderr, flush=True)
            skipped.append({"env": env_name, "reason": msg})
            continue
        for pred in cfg.predictors:
            mpath = zoo.resolve(models.get(env_name), env_name, "model")
            if (env_name, pred) in done:
                print(f"[{env_name}/{pred}] kept from {cfg.out}/table.json (--resume)", flush=True)
                k = next(i for i, r in enumerate(results) if (r["env"], r["predictor"]) == (env_name, pred))
                old = results[k].get("capped")
                if old is not None and old.get("cap_space", "raw") != cfg.cap_space:
                    print(f"[{env_name}/{pred}] re-running the capped cell with the {cfg.cap_space} L-inf budget", flush=True)
                    results[k] = recap(cfg, results[k], str(vpath), str(mpath) if pred == "model" else None)
                    write_outputs(cfg0, cfg, results, skipped)
                continue
            if pred == "model" and not _exists(mpath):
                msg = (f"skipping {env_name}/model: no prediction model at {mpath}.{{json,msgpack}} (train it with "
                       f"python experiments/train_model.py --env {env_name}, or pass --model {env_name}=PATH)")
                print(msg, file=sys.stderr, flush=True)
                skipped.append({"env": env_name, "predictor": "model", "reason": msg})
                continue
            print(f"[{env_name}/{pred}] running {len(cfg.deltas_for(env_name)) * len(cfg.budgets)} cells x {cfg.seeds} seeds",
                  flush=True)
            res = run_grid(cfg, env_name, pred, str(vpath), str(mpath) if pred == "model" else None)
            results.append(res)
            row = table_row(res)
            print(f"[{env_name}/{pred}] natural {row['natural_return']:.1f}; budget needed "
                  f"{row['budget_needed']}, attacked steps {row['attacked_steps_needed']}, Δ {row['delta']}, "
                  f"return {row['attacked_return']}; {res['wall_s']:.0f} s", flush=True)
            write_outputs(cfg0, cfg, results, skipped)  # after every (task, predictor): nothing is lost
    order = {(e, p): i for i, (e, p) in enumerate((e, p) for e in MUJOCO for p in ("model", "sim"))}
    results.sort(key=lambda r: order[(r["env"], r["predictor"])])
    md = write_outputs(cfg0, cfg, results, skipped)
    print(md)
    return {"table": [table_row(r) for r in results], "results": results, "skipped": skipped}

