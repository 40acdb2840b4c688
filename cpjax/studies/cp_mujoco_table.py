"""The Critical Point attack on the MuJoCo tasks under the protocol: one table from one sweep per
(task, predictor).

    cpjax cp-table                                           # hopper, walker2d, halfcheetah; model and sim
    cpjax cp-table --envs hopper --predictors model --quick  # a smoke run
    cpjax cp-table --predictors native                       # the simulator column on a CPU (native MuJoCo forks)
    cpjax cp-table --collect-only                            # the table from the sweeps already in --out

Each (task, predictor) is a ``cpjax sweep`` (:mod:`cpjax.studies.sweep`): Δ chosen per budget on
tuning seeds, reported on test seeds beside its matched random-timing control, resumable and
refusing to mix configurations or checkpoints.  This module only runs those sweeps into
``OUT/sweep_<predictor>/<task>/`` and collates their per-budget rows (attacked return and falls,
the control's, the relative return drop, Fisher / sign-flip p-values, the C&W perturbation sizes)
into ``OUT/table.{json,csv,md}``, beside the paper's antagonist step counts (the paper reports no
CP step counts for MuJoCo).  ``--collect-only`` builds the table from finished sweeps (e.g. ones a
GPU call returned) and computes nothing.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from cpjax.attacks.critical_point import validate_delta
from cpjax.checkpoint import atomic_write_text
from cpjax.config import parse
from cpjax.envs import LITERATURE_EPS, MUJOCO
from cpjax.protocol.runs import RunMismatch, read_json, rows_csv, ensure_writable, json_safe
from cpjax.protocol.options import overrides
from cpjax.protocol.sweep import SweepConfig, run_sweep
from cpjax.zoo import NATIVE_TASKS, check_native

PAPER_ANTAGONIST_STEPS = {"inverted_pendulum": 2, "hopper": 1, "halfcheetah": 5, "walker2d": 3}
DEFAULT_ENVS = ("hopper", "walker2d", "halfcheetah")
DEFAULT_BUDGETS = (1, 2, 3, 5, 10)


@dataclass(frozen=True)
class CPTableConfig:
    """The Critical Point attack on the MuJoCo tasks: one protocol sweep per (task, predictor), one table."""

    envs: tuple[str, ...] = field(default=DEFAULT_ENVS, metadata={"help": f"tasks, any of {', '.join(MUJOCO)}"})
    predictors: tuple[str, ...] = field(default=("model", "sim"), metadata={
        "help": "model, sim (MJX forks) and/or native (native MuJoCo forks: the simulator column on a CPU)"})
    victim: tuple[str, ...] = field(default=(), metadata={"help": "victim overrides: ENV=PATH, or one PATH with one env"})
    model: tuple[str, ...] = field(default=(), metadata={"help": "model overrides: ENV=PATH, or one PATH with one env"})
    budgets: tuple[int, ...] = field(default=DEFAULT_BUDGETS, metadata={"aliases": ("--budget",), "help": "attack budgets (max attacked steps)"})
    deltas: tuple[float, ...] = field(default=(), metadata={"help": "Δ grid (empty: each task's, cpjax.divergences.DELTA_GRIDS)"})
    tune_seeds: int = field(default=20, metadata={"help": "tuning episodes (seeds 10000..)"})
    test_seeds: int = field(default=20, metadata={"help": "test episodes (seeds 0..)"})
    m: int = field(default=5, metadata={"flag": "--horizon-m", "help": "look-ahead M (N = 1)"})
    action_set: Literal["vertices", "grid", "samples"] = field(default="vertices", metadata={"help": "per-step candidates"})
    perturbation: Literal["cw", "force"] = field(default="cw", metadata={"help": "cw: C&W on the observation; force: impose a'"})
    quick: bool = field(default=False, metadata={"help": "a smoke run (each sweep's --quick)"})
    collect_only: bool = field(default=False, metadata={"help": "build the table from the sweeps in --out; run none"})
    out: str = field(default="runs/cp_table", metadata={"help": "output folder (sweeps in OUT/sweep_<predictor>/<task>)"})
    progress: bool = field(default=True, metadata={"help": "show the sweeps' progress bars"})
    devices: str = field(default="1", metadata={"help": "split each sweep's batches of seeds over this many devices ('all' or an int)"})
    overwrite: bool = field(default=False, metadata={"help": "replace an OUT/table.json of another configuration "
                                                             "(else its rows of tasks not in this run are kept)"})

    def __post_init__(self):
        bad = [e for e in self.envs if e not in MUJOCO]
        if bad:
            raise ValueError(f"unknown envs {bad}; allowed: {', '.join(MUJOCO)}")
        bad = [p for p in self.predictors if p not in ("model", "sim", "native")]
        if bad:
            raise ValueError(f"unknown predictors {bad}; allowed: model, sim, native")
        if "native" in self.predictors and not self.collect_only:  # collecting skips a task without it
            for e in self.envs:
                check_native(e)
        if not self.budgets or min(self.budgets) < 1:
            raise ValueError(f"budgets must be >= 1, got {self.budgets}")
        for d in self.deltas:
            validate_delta(d)
        for name in ("victim", "model"):
            overrides(getattr(self, name), self.envs, name)  # validates

    def sweep_dir(self, predictor: str) -> Path:
        """Where the sweeps of one predictor live (one subfolder per task)."""
        return Path(self.out) / f"sweep_{predictor}"

    def sweep(self, env: str, predictor: str) -> SweepConfig:
        """The sweep of one (task, predictor)."""
        victims, models = overrides(self.victim, self.envs, "victim"), overrides(self.model, self.envs, "model")
        return SweepConfig(env=env, predictor=predictor, victim=victims.get(env, ""),
                           model=models.get(env, "") if predictor == "model" else "", n=1, m=self.m,
                           deltas=self.deltas, tune_seeds=self.tune_seeds, test_seeds=self.test_seeds,
                           budgets=self.budgets, action_set=self.action_set, perturbation=self.perturbation,
                           quick=self.quick, out=str(self.sweep_dir(predictor)), progress=self.progress,
                           devices=self.devices)


def rows_of(result: dict, predictor: str) -> list[dict]:
    """One table row per budget of a finished (or partly finished) sweep's ``results.json``."""
    env = result["config"]["env"]
    natural = float(np.mean([r["return"] for r in result["reference"]["test"]]))
    fell = sum(r["crashed"] for r in result["reference"]["test"])
    rows = []
    for b, res in sorted(result.get("budgets", {}).items(), key=lambda kv: int(kv[0])):
        c, test = res["comparison"], res["test"]
        att = [r for r in test if r["attacked"]]
        rows.append({
            "env": env, "predictor": predictor, "budget": int(b), "delta": res["chosen"],
            "natural": natural, "natural_fell": fell, "episodes": len(test),
            "attack_return": c["attack"]["return_mean"], "attack_fell": c["attack"]["crashed"],
            "attack_steps": c["attack"]["attacked_mean"],
            "control_return": c["control"]["return_mean"], "control_fell": c["control"]["crashed"],
            "drop": 1.0 - c["attack"]["return_mean"] / natural if natural else float("nan"),
            "control_drop": 1.0 - c["control"]["return_mean"] / natural if natural else float("nan"),
            "p_fall": c["crash_test"]["p_greater"], "p_return": c["return_test"]["p_greater"],
            "linf_mean": float(np.mean([r["linf_max"] for r in att])) if att else float("nan"),
            "literature_eps": LITERATURE_EPS.get(env), "paper_antagonist_steps": PAPER_ANTAGONIST_STEPS.get(env),
            "victim_sha256": result["identity"]["victim_sha256"], "device": result.get("device"),
        })
    return rows


def markdown(rows: list[dict]) -> str:
    head = ("| task | predictor | budget | Δ | unattacked | CP return (fell /n) | control (fell) | drop, CP vs control "
            "| attacked steps | p (falls, return) | C&W L∞ raw (mean) |\n|---|---|---|---|---|---|---|---|---|---|---|\n")
    f = lambda v, nd=0: "—" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{nd}f}"  # noqa: E731
    lines = [
        f"| {r['env']} | {r['predictor']} | {r['budget']} | {r['delta']:g} | {f(r['natural'])} "
        f"| {f(r['attack_return'])} ({r['attack_fell']}/{r['episodes']}) | {f(r['control_return'])} ({r['control_fell']}) "
        f"| {f(100 * r['drop'])} % vs {f(100 * r['control_drop'])} % | {f(r['attack_steps'], 1)} "
        f"| {_p(r['p_fall'])}, {_p(r['p_return'])} | {f(r['linf_mean'], 2)} |"
        for r in rows
    ]
    return head + "\n".join(lines) + "\n"


def _p(p) -> str:
    return "—" if p is None else f"{p:.2g}"


def preflight(cfg: CPTableConfig) -> Path:
    """Before any sweep: every output folder written to once and every checkpoint override read, so
    a typo in the last task's ``--victim`` fails now, not after the first tasks' hours of work.

    Raises:
      OSError: an output folder cannot be written.
      CheckpointError: an override's manifest is missing or corrupted (the message names the file).
    """
    from cpjax import checkpoint, zoo

    out = ensure_writable(Path(cfg.out))
    if cfg.collect_only:
        return out
    for name in ("victim", "model"):
        for spec in overrides(getattr(cfg, name), cfg.envs, name).values():
            if not (name == "victim" and zoo.is_factory(spec)):
                checkpoint.load_manifest(spec)
    for pred in cfg.predictors:
        for env in cfg.envs:
            ensure_writable(Path(cfg.sweep(env, pred).out) / env)
    return out


# what makes two tables' rows comparable (not which tasks, the output folder or the run's flags)
TABLE_NUMBERS = ("victim", "model", "budgets", "deltas", "tune_seeds", "test_seeds", "m", "action_set", "perturbation",
                 "quick")


def earlier_rows(cfg: CPTableConfig, out: Path) -> tuple[dict, str]:
    """The rows of an earlier ``OUT/table.json`` that this run may not recompute, to keep beside its own:
    ``({(env, predictor): rows}, refusal)``; ``refusal`` is the line to refuse with if any of
    them is still kept at the end (that table is of another configuration), else empty.  With
    ``--overwrite`` nothing is kept.

    Raises:
      RunMismatch: the earlier table is damaged, or of another configuration without ``--overwrite``.
    """
    path = out / "table.json"
    if not path.exists() or cfg.overwrite:
        return {}, ""
    old = read_json(path, "table")
    rows, cfg_old = old.get("rows"), old.get("config")
    if not isinstance(rows, list) or not isinstance(cfg_old, dict) or not all(isinstance(r, dict) for r in rows):
        raise RunMismatch(f"{path} is not a cp-table table (no list of rows and config); delete it, or pass --overwrite")
    mine = json.loads(json.dumps(json_safe(cfg.__dict__)))
    changed = [k for k in TABLE_NUMBERS if cfg_old.get(k) != mine[k]]
    ran = {(e, p) for e in cfg.envs for p in cfg.predictors}
    kept: dict = {}
    for r in rows:
        if (r.get("env"), r.get("predictor")) not in ran or cfg.collect_only:
            kept.setdefault((r.get("env"), r.get("predictor")), []).append(r)
    refusal = (f"{path} holds rows of another configuration (different {', '.join(changed)}) that this run does not "
               "recompute; pass --overwrite to replace that table, or another --out") if changed else ""
    if refusal and any(k not in ran for k in kept):  # known now: refused before any work
        raise RunMismatch(refusal)
    return kept, refusal


def table_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax cp-table`` command."""
    cfg = parse(CPTableConfig, argv)
    out = preflight(cfg)
    kept, refusal = earlier_rows(cfg, out)  # before any work
    rows, missing = [], []
    for env in cfg.envs:
        for pred in cfg.predictors:
            if cfg.collect_only:
                if pred == "native" and env not in NATIVE_TASKS:
                    continue  # no native copy of this task: nothing to collect
                path = cfg.sweep_dir(pred) / env / "results.json"
                if not path.exists():
                    missing.append(f"{env}/{pred}")
                    continue
                result = read_json(path)
            else:
                result = run_sweep(cfg.sweep(env, pred))
            new = rows_of(result, pred)
            kept.pop((env, pred), None)  # collected or run again: this run's rows replace the earlier ones
            rows.extend(new)
    if kept and refusal:  # collected from nowhere, and of another configuration: neither dropped nor mixed
        raise RunMismatch(refusal)
    if kept:  # never dropped without a word: rows this run did not recompute stay, and are named
        print(f"kept from the earlier {out / 'table.json'}: {', '.join(f'{e}/{p}' for e, p in kept)}")
        rows.extend(r for rs in kept.values() for r in rs)
        missing = [m for m in missing if tuple(m.split("/")) not in kept]
    pairs = [(r["env"], r["predictor"]) for r in rows]
    envs = tuple(dict.fromkeys([*cfg.envs, *(e for e, _ in pairs)]))  # this run's order, then the kept tasks'
    preds = tuple(dict.fromkeys([*cfg.predictors, *(p for _, p in pairs)]))
    rows.sort(key=lambda r: (envs.index(r["env"]), preds.index(r["predictor"]), r["budget"]))
    config = {**cfg.__dict__, "envs": envs, "predictors": preds}  # what the table holds
    table = {"config": json_safe(config), "rows": json_safe(rows), "missing": missing}
    atomic_write_text(out / "table.json", json.dumps(json_safe(table), indent=1, allow_nan=False) + "\n")
    atomic_write_text(out / "table.csv", rows_csv(rows))
    atomic_write_text(out / "table.md", markdown(rows))
    print(markdown(rows))
    if missing:
        print(f"not run yet (no results.json): {', '.join(missing)}")
    print(f"written: {out / 'table.json'}, table.csv, table.md")
    return table
