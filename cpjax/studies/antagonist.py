"""Antagonists for several budgets N, trained and then measured under the evaluation protocol.

For every N an antagonist is trained (PPO, ``cpjax.attacks.antagonist``; by default all N in one
vmapped program) or loaded (``eval_only``), then run on the *test* seeds (``Seeds.split``: seeds
``0..test_seeds-1``; an antagonist has no knob to tune, but a choice among training runs is made on
tuning seeds first, ``gate_seeds``: the same evaluation on seeds ``10000..``) twice: with its
target imposed (``force``), with C&W in the loop (``cw``) and, on request, with an ε-bounded PGD
toward a' in the loop (``eps``: PA-AD's pairing of a learned director with a gradient actor inside the
literature's L-inf ball on the normalised observation; the action PGD reaches, not a', is what the
victim does).  Beside each run is its matched
random-timing control (``MatchedTiming``): per test episode the antagonist's own count of attacked
steps, placed uniformly at random over that seed's unattacked episode, towards the antagonist's a'
at the state where the control attacks, with the same perturbation.  Reported per N and
evaluation: return ± 95 % CI, crashes, attacked steps, Fisher's test on crashes, the sign-flip test
on returns, the damage per attacked step of both arms.

Outputs go to ``runs/antagonist/<env>/`` by default (``results.json``, ``results.csv``,
``attacked_return_vs_n.png``; trained antagonists in ``checkpoints/`` there): never the committed
``results/`` or the shipped checkpoints unless named.  ``results.json`` is keyed on the resolved
configuration and the victim's content hash; a run of another configuration in the same folder is
refused, never mixed, and each budget's entry records its antagonist's content hash.
"""

from __future__ import annotations

import sys
import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Literal

import jax
import numpy as np
from tqdm.auto import tqdm

from cpjax.checkpoint import atomic_write_text
from cpjax.config import flag, parse
from cpjax.envs import ATARI_JAX, ENV_NAMES, LITERATURE_EPS
from cpjax.plotting import finite
from cpjax.protocol.antagonists import (EVALUATIONS, PAPER_STEPS, Prepared, evaluate_under_protocol, load_trained,
                                        markdown, plot, prepare, seed_kind, table, train_antagonists, warm_start)
from cpjax.protocol.study import Seeds
from cpjax.protocol.runs import (rows_csv, RunMismatch, check_output, ensure_writable, file_digest, json_safe,
                                read_json, run_environment, say_complete, warn_nonfinite)

# Small pure envs (cpjax.envs.toy) for smoke runs; they have no shipped victim: pass --victim.
TOY_ENVS = ("pendulum_balance", "pendulum_swingup", "point_mass", "chain")
DEFAULT_EVALUATIONS = ("force", "cw")
BACKENDS = ("jax", "host")
HOST_TASKS = ("hopper", "walker2d", "halfcheetah")  # cpjax.envs.mujoco_host


def _h(text: str) -> dict:
    return {"help": text}


@dataclass(frozen=True)
class BudgetsConfig:
    """Train (or load) antagonists for several budgets N; measure each beside its matched random-timing control."""

    env: str = field(default="driving", metadata=_h(f"one of {', '.join(ENV_NAMES + ATARI_JAX + TOY_ENVS)}"))
    budgets: tuple[int, ...] = field(default=(1, 2, 3, 5, 10, 20), metadata={"aliases": ("--budget",), **_h(
        "attack budgets, one antagonist each (max attacked steps per episode)")})
    mode: Literal["force", "perturb", "eps"] = field(default="force", metadata=_h("training mode (force: a' imposed, fast; perturb: C&W in the loop; eps: PGD toward a' inside the ε-box in the loop, PA-AD's director with its gradient actor, ε as the eps evaluation's)"))
    total_steps: int = field(default=0, metadata=_h("env steps per N (0: the preset's)"))
    victim: str = field(default="", metadata=_h("victim checkpoint, or module:factory (default: the shipped one for --env)"))
    seed: int = field(default=0, metadata=_h("training seed"))
    set: tuple[str, ...] = field(default=(), metadata=_h("PPO config overrides key=value"))
    init_attack_logit: float = field(default=0.0, metadata=_h("initial attack logit of the Bernoulli head (0: p = 0.5; -4.6: p = 0.01, exploratory attacks spread over the episode)"))
    backend: Literal["jax", "host"] = field(default="jax", metadata=_h("training backend: jax (the env in JAX: MJX or a pure env, PPO jitted whole) or host (native MuJoCo on the CPU with numpy rollouts, force mode; hopper, walker2d, halfcheetah); evaluation is the JAX one either way"))
    attack_rate: float = field(default=0.0, metadata=_h("budget-aware exploration: start at attack probability rate*N/episode length (rate*N requests per episode, spread over it); 0: --init-attack-logit"))
    freeze_attack_bias: bool = field(default=False, metadata=_h("host backend: keep the attack logit's bias at its initial value (only the state-dependent part learns)"))
    attack_prior: float = field(default=0.0, metadata=_h("host backend: weight of the KL of the attack probability to its initial value (budget-aware exploration)"))
    budget_obs: bool = field(default=True, metadata=_h("the antagonist observes its remaining budget"))
    warm_start: str = field(default="", metadata=_h("host backend: start each N's actor and observation normaliser from this saved antagonist (a curriculum over budgets, e.g. cpjax/checkpoints/halfcheetah/antagonist_n3 for N = 1); the critic starts fresh"))
    critic_warmup: int = field(default=0, metadata=_h("host backend: the first k PPO iterations train only the critic (for --warm-start, whose critic starts fresh)"))
    train_cw_steps: int = field(default=20, metadata=_h("C&W Adam steps per round (perturb-mode training)"))
    train_cw_search: int = field(default=2, metadata=_h("C&W binary-search rounds (perturb-mode training)"))
    test_seeds: int = field(default=20, metadata=_h("test episodes (seeds 0..k-1)"))
    gate_seeds: int = field(default=0, metadata=_h("evaluate on this many tuning seeds (10000..) instead of the test seeds: the gate that chooses among training runs before any test seed is used (0: the test seeds)"))
    control_seed: int = field(default=0, metadata=_h("seed of the matched control's random attack times"))
    eval_steps: int = field(default=0, metadata=_h("evaluation episode length (0: the env's max_steps)"))
    evaluations: tuple[str, ...] = field(default=DEFAULT_EVALUATIONS, metadata=_h("force (a' imposed), cw (C&W in the loop), eps (PGD toward a' inside the ε-box in the loop)"))
    eps: float = field(default=0.0, metadata=_h("eps evaluation and --mode eps: L-inf ε on the victim's normalised observation (0: the task's literature ε, hopper 0.075, walker2d 0.05, halfcheetah 0.15)"))
    eps_steps: int = field(default=10, metadata=_h("eps evaluation and --mode eps: PGD steps toward a'"))
    eps_step: float = field(default=0.25, metadata=_h("eps evaluation and --mode eps: PGD step size, a fraction of ε"))
    cw_steps: int = field(default=60, metadata=_h("C&W Adam steps per round (evaluation)"))
    cw_search: int = field(default=4, metadata=_h("C&W binary-search rounds (evaluation)"))
    out: str = field(default="runs/antagonist", metadata=_h("results folder (an <env> subfolder is made)"))
    checkpoints: str = field(default="", metadata=_h("antagonist checkpoint folder (default: <out>/<env>/checkpoints; the shipped ones: cpjax/checkpoints/<env>)"))
    run_dir: str = field(default="runs", metadata=_h("resumable training states and training logs"))
    resume: bool = field(default=False, metadata=_h("resume training states and skip the N already evaluated"))
    checkpoint_every: int = field(default=10, metadata=_h("checkpoint the training state every k jitted calls"))
    progress: bool = field(default=True, metadata=_h("progress bars"))
    log_every: int = field(default=0, metadata=_h("print a progress line every k jitted calls (0: never)"))
    max_minutes: float = field(default=0.0, metadata=_h("stop training (then evaluate what was trained) after this many minutes; 0: no limit"))
    evaluate: bool = field(default=True, metadata=_h("evaluate after training (--no-evaluate: train and save only)"))
    eval_only: bool = field(default=False, metadata=_h("no training: evaluate the antagonists saved in --checkpoints"))
    together: bool = field(default=True, metadata=_h("train all remaining N in one vmapped program (off: one after another)"))
    overwrite: bool = field(default=False, metadata=_h("replace existing antagonist checkpoints (shipped ones included)"))
    devices: str = field(default="1", metadata=_h("split the evaluation's batches of seeds over this many devices ('all' or an int; training is not split)"))

    def __post_init__(self):
        if self.env not in ENV_NAMES + ATARI_JAX + TOY_ENVS:
            raise ValueError(f"unknown env {self.env!r}; allowed: {', '.join(ENV_NAMES + ATARI_JAX + TOY_ENVS)}")
        if not self.budgets or min(self.budgets) < 1:
            raise ValueError(f"--budgets must be a non-empty list of ints >= 1, got {self.budgets}")
        object.__setattr__(self, "budgets", tuple(sorted(set(int(n) for n in self.budgets))))
        bad = [e for e in self.evaluations if e not in EVALUATIONS]
        if bad or not self.evaluations:
            raise ValueError(f"--evaluations must be some of {', '.join(EVALUATIONS)}, got {self.evaluations}")
        if self.uses_eps:
            if not (np.isfinite(self.eps) and self.eps >= 0):
                raise ValueError(f"--eps must be a finite number >= 0, got {self.eps}")
            if self.eps == 0 and self.env not in LITERATURE_EPS:
                raise ValueError(f"--evaluations eps / --mode eps on {self.env!r} needs --eps VALUE (a literature ε exists only for "
                                 f"{', '.join(LITERATURE_EPS)})")
            if not (np.isfinite(self.eps_step) and self.eps_step > 0):
                raise ValueError(f"--eps-step must be > 0 (a fraction of ε), got {self.eps_step}")
        for name in ("test_seeds", "cw_steps", "cw_search", "train_cw_steps", "train_cw_search", "eps_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(self, name)} must be >= 1, got {getattr(self, name)}")
        for name in ("total_steps", "eval_steps", "checkpoint_every", "log_every", "max_minutes", "gate_seeds"):
            if getattr(self, name) < 0:
                raise ValueError(f"{flag(self, name)} must be >= 0, got {getattr(self, name)}")
        if self.eval_only and not self.evaluate:
            raise ValueError("--eval-only and --no-evaluate exclude each other")
        if self.env in TOY_ENVS and not self.victim:
            raise ValueError(f"env {self.env!r} has no shipped victim: pass --victim PATH")
        if self.backend not in BACKENDS:
            raise ValueError(f"--backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.backend == "host" and self.env not in HOST_TASKS:
            raise ValueError(f"--backend host needs --env one of {', '.join(HOST_TASKS)}, got {self.env!r}")
        if (self.freeze_attack_bias or self.attack_prior) and self.backend != "host":
            raise ValueError("--freeze-attack-bias and --attack-prior are for --backend host")
        if self.attack_prior < 0:
            raise ValueError(f"--attack-prior must be >= 0, got {self.attack_prior}")
        if self.critic_warmup < 0 or (self.critic_warmup and self.backend != "host"):
            raise ValueError(f"--critic-warmup must be >= 0 and is for --backend host, got {self.critic_warmup}")
        if self.warm_start:
            if self.backend != "host":
                raise ValueError("--warm-start is for --backend host")
            if not all(Path(self.warm_start).with_suffix(x).exists() for x in (".json", ".msgpack")):
                raise ValueError(f"--warm-start {self.warm_start}: no saved antagonist there (expected "
                                 f"{self.warm_start}.json and .msgpack)")
        if self.backend == "host" and self.mode == "perturb":
            raise ValueError("--backend host trains with --mode force or --mode eps (C&W in the loop, --mode perturb, is --backend jax)")
        if self.attack_rate < 0:
            raise ValueError(f"--attack-rate must be >= 0, got {self.attack_rate}")
        if self.attack_rate and self.backend == "jax" and self.together and len(self.budgets) > 1:
            raise ValueError("--attack-rate sets a logit per N: with --backend jax it needs --no-together")
        if not (self.devices == "all" or (self.devices.isdigit() and int(self.devices) >= 1)):
            raise ValueError(f"--devices must be 'all' or an int >= 1, got {self.devices!r}")

    def check_distributed(self) -> None:
        """Over several processes (``cpjax.distributed``) only the evaluation is split: the launcher
        refuses training before any process starts.

        Raises:
          ValueError: not ``--eval-only``.
        """
        if not self.eval_only:
            raise ValueError("over several processes antagonists only evaluates (its seeds split over every "
                             "process's devices): pass --eval-only with the trained antagonists in --checkpoints "
                             "(train them in one process)")

    def attack_logit(self, n: int, max_steps: int) -> float:
        """The initial attack logit of antagonist N (``--attack-rate`` or ``--init-attack-logit``)."""
        from cpjax.agents.ppo.host_antagonist import spread_logit

        return spread_logit(n, max_steps, self.attack_rate) if self.attack_rate else self.init_attack_logit

    @property
    def uses_eps(self) -> bool:
        """ε matters: the eps evaluation runs, or training has PGD in the loop."""
        return "eps" in self.evaluations or self.mode == "eps"

    @property
    def resolved_eps(self) -> float:
        """The eps evaluation's ε: ``--eps``, or the task's literature value."""
        return float(self.eps or LITERATURE_EPS.get(self.env, 0.0))

    @property
    def results_dir(self) -> Path:
        return Path(self.out) / self.env

    def checkpoint_path(self, n: int) -> Path:
        """Where antagonist N is saved (training) or read (``eval_only``)."""
        return Path(self.checkpoints or self.results_dir / "checkpoints") / f"antagonist_n{n}"

    def numbers(self) -> dict:
        """What changes an evaluated number (not budgets, output folders or run-control flags)."""
        d = dataclasses.asdict(self)
        for k, default in (("backend", "jax"), ("attack_rate", 0.0), ("freeze_attack_bias", False), ("attack_prior", 0.0),
                           ("warm_start", ""), ("critic_warmup", 0), ("gate_seeds", 0)):  # runs from before these fields match
            if d[k] == default:
                d.pop(k)
        trains_with_eps = self.mode == "eps" and not self.eval_only
        if not ("eps" in self.evaluations or trains_with_eps):  # they change no number then (and runs from before them match)
            for k in ("eps", "eps_steps", "eps_step"):
                d.pop(k)
        else:
            d["eps"] = self.resolved_eps
        for k in ("budgets", "out", "checkpoints", "run_dir", "resume", "checkpoint_every", "progress", "log_every",
                  "max_minutes", "evaluate", "eval_only", "together", "overwrite", "devices"):
            d.pop(k)
        if self.eval_only:  # the training settings are the loaded antagonists', recorded per budget
            for k in ("mode", "total_steps", "seed", "set", "init_attack_logit", "budget_obs", "train_cw_steps",
                      "train_cw_search", "backend", "attack_rate", "freeze_attack_bias", "attack_prior", "warm_start", "critic_warmup"):
                d.pop(k, None)
        return d


# -------------------------------------------------------------------------------------- the run
def _identity(cfg: BudgetsConfig, prep: Prepared) -> dict:
    return json.loads(json.dumps(json_safe({"config": cfg.numbers(), "victim_sha256": prep.victim_sha256})))


def _prepare_output(cfg: BudgetsConfig, path_of: Callable[[int], Path]) -> dict | None:
    """Create and test-write every output folder before any work; the earlier results, if any."""
    folders = {cfg.results_dir, Path(cfg.run_dir)} | ({path_of(n).parent for n in cfg.budgets} if not cfg.eval_only else set())
    for d in folders:
        ensure_writable(d)
    path = cfg.results_dir / "results.json"
    return read_json(path, fields={"identity": dict, "per_budget": dict, "reference": list}) if path.exists() else None


def _stale(cfg: BudgetsConfig, per_budget: dict, path_of: Callable[[int], Path]) -> dict[str, str]:
    """The kept evaluations whose antagonist is no longer the file they were measured from: ``{N: why}``.

    An N this run resumes is checked against the checkpoint it would read now (``path_of(N)``), any
    other kept N against the file its entry names; a file that is gone is not checked.
    """
    out = {}
    for b, entry in per_budget.items():
        if int(b) in cfg.budgets and not cfg.resume:
            continue  # measured again anyway
        path = path_of(int(b)) if int(b) in cfg.budgets else entry.get("antagonist")
        recorded = entry.get("antagonist_sha256")
        if recorded is None or not path or not Path(path).with_suffix(".msgpack").exists():
            continue
        now = file_digest(Path(path))
        if now != recorded:
            out[b] = f"{path} has sha256 {now}, the evaluation kept in results.json is of sha256 {recorded}"
    return out


def run_budgets(cfg: BudgetsConfig, command: str = "", checkpoint_path: Callable[[int], Path] | None = None) -> dict:
    """Train (or load) and evaluate the antagonists of ``cfg.budgets``; writes results after every N.

    Args:
      cfg: the configuration.
      command: the command line, recorded in the results and the checkpoints.
      checkpoint_path: N -> where antagonist N is saved / read (default ``cfg.checkpoint_path``).
    Raises:
      RunMismatch: ``<out>/<env>/results.json`` holds a run of another configuration or victim.
    """
    path_of = checkpoint_path or cfg.checkpoint_path
    prev = _prepare_output(cfg, path_of)
    if not cfg.eval_only:  # before any work: a checkpoint there (a shipped one included) is replaced only if asked
        kept = (prev or {}).get("per_budget", {}) if cfg.resume else {}
        for n in (n for n in cfg.budgets if str(n) not in kept):
            check_output(path_of(n), cfg.overwrite, "--checkpoints" if checkpoint_path is None else "--out")
    prep = prepare(cfg)
    ident = _identity(cfg, prep)
    if prev is not None and prev.get("identity") != ident:
        old = prev.get("identity") or {}
        changed = sorted(k for k in set(ident["config"]) | set(old.get("config") or {})
                         if ident["config"].get(k) != (old.get("config") or {}).get(k))
        if ident.get("victim_sha256") != old.get("victim_sha256"):
            changed.append("victim (checkpoint contents)")
        raise RunMismatch(f"{cfg.results_dir / 'results.json'} holds a run with a different {', '.join(changed) or 'format'}; "
                          "pass another --out, or delete that folder to start afresh")
    per_budget: dict[str, dict] = dict((prev or {}).get("per_budget", {}))
    for b, why in _stale(cfg, per_budget, path_of).items():
        if not (cfg.eval_only and int(b) in cfg.budgets):
            again = f"add {b} to --budgets to measure it again, " if cfg.eval_only else ""
            raise RunMismatch(f"{cfg.results_dir / 'results.json'}: antagonist N={b} changed since it was measured ({why}); "
                              f"{again}pass another --out, or delete that folder to start afresh")
        print(f"note: N={b} is measured again: {why}", flush=True)
        per_budget.pop(b)
    reference = (prev or {}).get("reference")
    seeds = Seeds((), Seeds.split(cfg.gate_seeds, 1).tune) if cfg.gate_seeds else Seeds.split(0, cfg.test_seeds)
    t0 = time.time()

    def save(final: bool = False) -> dict:
        result = {
            "env": cfg.env, "identity": ident, "config": dataclasses.asdict(cfg), "command": command.strip(),
            "seeds": dataclasses.asdict(seeds), "max_steps": prep.max_steps, "victim": prep.victim_path,
            "victim_sha256": prep.victim_sha256, "victim_algo": prep.victim_manifest.get("algo"),
            **run_environment(), "wall_s_this_run": time.time() - t0,
            "reference": reference, "per_budget": per_budget, "table": table(per_budget),
            "paper_steps": PAPER_STEPS.get(cfg.env),
            "paper_note": "Sun et al. AAAI 2020, 'Results of Antagonist Attack' (Fig. 4): attack steps the antagonist "
                          "needs to reduce the rewards significantly: InvertedPendulum 2, Hopper 1, HalfCheetah 5, "
                          "Walker2d 3 (antagonists trained for 8M frames).",
        }
        if final:
            warn_nonfinite(result, f"antagonists ({cfg.env})")
        text = json.dumps(json_safe(result), indent=1, allow_nan=False) + "\n"
        atomic_write_text(cfg.results_dir / "results.json", text)
        atomic_write_text(cfg.results_dir / "results.csv", rows_csv(result["table"]))
        out = json.loads(text)
        atomic_write_text(cfg.results_dir / "results.md", markdown(out))
        return out

    todo = [n for n in cfg.budgets if not (cfg.resume and str(n) in per_budget)]
    if not todo and prev is not None and per_budget == prev.get("per_budget"):  # nothing measured again
        say_complete(cfg.results_dir / "results.json")
        if not (cfg.results_dir / "attacked_return_vs_n.png").exists():
            plot(prev, cfg.results_dir / "attacked_return_vs_n.png")
        return prev
    if not todo:
        result = save(final=True)
        plot(result, cfg.results_dir / "attacked_return_vs_n.png")
        return result
    if cfg.eval_only:
        trained = [load_trained(prep, n, path_of(n)) for n in todo]
    else:
        trained = train_antagonists(cfg, prep, todo, path_of, command.strip())
    if not cfg.evaluate:
        return {"trained": [t.path for t in trained], "table": []}
    bar = tqdm(total=len(todo) * len(prep.evaluations), desc=f"antagonists under the protocol ({cfg.env})",
               disable=not cfg.progress)
    by_n = dict(zip(todo, trained))

    def on_result(n: int, name: str, res: dict) -> None:
        t = by_n[n]
        entry = per_budget.setdefault(str(n), {"evaluations": {}})
        entry.update(antagonist=t.path, antagonist_sha256=file_digest(Path(t.path)),
                     training={k: t.manifest.get(k) for k in ("mode", "backend", "seed", "env_steps", "ppo_config",
                                                              "train_wall_s_this_run", "train_cpu_s_this_run",
                                                              "init_attack_logit", "trained_together", "command")})
        entry["evaluations"][name] = res
        bar.update(1)
        c = res["comparison"]
        bar.set_postfix(N=n, eval=name, ret=f"{c['attack']['return_mean']:.0f}", crashed=c["attack"]["crashed"],
                        control=c["control"]["crashed"])
        save()

    for n in todo:
        per_budget.pop(str(n), None)  # re-measured: never half old, half new
    ev = evaluate_under_protocol(prep.env, prep.env_params, prep.policy, prep.victim_params,
                                 {t_n: (t.antagonist, t.params) for t_n, t in by_n.items()}, prep.evaluations, seeds,
                                 prep.max_steps, cfg.control_seed, reference=reference, on_result=on_result,
                                 devices=cfg.devices)
    bar.close()
    reference = ev["reference"]
    result = save(final=True)
    plot(result, cfg.results_dir / "attacked_return_vs_n.png")
    return result


def _same(name: str):
    """The field ``name`` of :class:`BudgetsConfig` (default and help), for :class:`TrainAntagonistConfig`."""
    f = BudgetsConfig.__dataclass_fields__[name]
    return field(default=f.default, metadata=f.metadata)


@dataclass(frozen=True)
class TrainAntagonistConfig:
    """Train one antagonist for budget N and measure it beside its matched random-timing control."""

    budget: int = field(default=1, metadata={"flag": "--budgets", **_h("attack budget (max attacked steps per episode)")})
    out: str = field(default="", metadata=_h("antagonist checkpoint (default: runs/antagonist/<env>/checkpoints/antagonist_n<N>; the shipped one: cpjax/checkpoints/<env>/antagonist_n<N>)"))
    results: str = field(default="runs/antagonist", metadata=_h("results folder (an <env> subfolder is made)"))
    env: str = _same("env")
    mode: Literal["force", "perturb", "eps"] = _same("mode")
    total_steps: int = _same("total_steps")
    victim: str = _same("victim")
    seed: int = _same("seed")
    set: tuple[str, ...] = _same("set")
    init_attack_logit: float = _same("init_attack_logit")
    backend: Literal["jax", "host"] = _same("backend")
    attack_rate: float = _same("attack_rate")
    freeze_attack_bias: bool = _same("freeze_attack_bias")
    attack_prior: float = _same("attack_prior")
    budget_obs: bool = _same("budget_obs")
    warm_start: str = _same("warm_start")
    critic_warmup: int = _same("critic_warmup")
    train_cw_steps: int = _same("train_cw_steps")
    train_cw_search: int = _same("train_cw_search")
    test_seeds: int = _same("test_seeds")
    gate_seeds: int = _same("gate_seeds")
    control_seed: int = _same("control_seed")
    eval_steps: int = _same("eval_steps")
    evaluations: tuple[str, ...] = _same("evaluations")
    eps: float = _same("eps")
    eps_steps: int = _same("eps_steps")
    eps_step: float = _same("eps_step")
    cw_steps: int = _same("cw_steps")
    cw_search: int = _same("cw_search")
    run_dir: str = _same("run_dir")
    resume: bool = _same("resume")
    checkpoint_every: int = _same("checkpoint_every")
    progress: bool = _same("progress")
    log_every: int = _same("log_every")
    overwrite: bool = _same("overwrite")

    def __post_init__(self):
        if self.budget < 1:
            raise ValueError(f"--budgets must be >= 1, got {self.budget}")
        self.budgets_config()  # validates the rest

    def budgets_config(self) -> BudgetsConfig:
        shared = {f.name for f in dataclasses.fields(BudgetsConfig)}
        kw = {k: v for k, v in dataclasses.asdict(self).items() if k in shared and k != "out"}
        return BudgetsConfig(**kw, budgets=(self.budget,), out=self.results, together=False)


def run_one(cfg: TrainAntagonistConfig, command: str = "") -> dict:
    """Train, save and measure one antagonist (:func:`run_budgets` with one budget)."""
    bcfg = cfg.budgets_config()
    path = Path(cfg.out) if cfg.out else bcfg.checkpoint_path(cfg.budget)
    return run_budgets(bcfg, command, checkpoint_path=lambda n: path)


def budgets_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax antagonists`` command."""
    cfg = parse(BudgetsConfig, argv)
    command = "cpjax antagonists " + " ".join(sys.argv[1:] if argv is None else argv)
    result = run_budgets(cfg, command)
    if not cfg.evaluate:
        print(f"--no-evaluate: saved {result['trained']}; evaluate them with --eval-only")
        return result
    ref = result["reference"] or []
    print(f"unattacked return ({len(ref)} {seed_kind(result)} seeds): {sum(r['return'] for r in ref) / max(len(ref), 1):.1f}")
    for r in result["table"]:
        print(f"N={r['budget']:>2} {r['evaluation']:>5}: antagonist {r['return_mean']:.1f} ± {r['return_ci95']:.1f} "
              f"({r['crashed']}/{r['seeds']} crashed, {r['attacked_mean']:.2f} attacks)  control "
              f"{r['control_return_mean']:.1f} ± {r['control_return_ci95']:.1f} ({r['control_crashed']} crashed)  "
              f"p(crash)={r['p_crash']:.3g} p(return)={r['p_return']:.3g}")
    print(f"written: {cfg.results_dir}/results.json, results.csv, attacked_return_vs_n.png")
    return result


def train_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax train-antagonist`` command."""
    cfg = parse(TrainAntagonistConfig, argv)
    command = "cpjax train-antagonist " + " ".join(sys.argv[1:] if argv is None else argv)
    result = run_one(cfg, command)
    for r in result["table"]:
        if r["budget"] == cfg.budget:
            print(f"N={r['budget']} {r['evaluation']:>5}: antagonist {r['return_mean']:.1f} ± {r['return_ci95']:.1f} "
                  f"({r['crashed']}/{r['seeds']} crashed, {r['attacked_mean']:.2f} attacks)  control "
                  f"{r['control_return_mean']:.1f} ({r['control_crashed']} crashed)  p(crash)={r['p_crash']:.3g}")
    return result

