"""Antagonists for N = 1..5 attack steps: attacked return vs N (the paper's Fig. 4 for one env).

    python experiments/antagonist_budgets.py --env inverted_pendulum
    python experiments/antagonist_budgets.py --env driving --budgets 1 2 3 --total-steps 500000 --resume

For every N, ``experiments/train_antagonist.py``'s ``run`` trains (or resumes) an antagonist, saves it
to cpjax/checkpoints/<env>/antagonist_n<N> and evaluates it over ``--eval-seeds`` seeds with the
target imposed (force) and with C&W in the loop.  Written after every N (atomically):
results/antagonist/<env>/results.json (+ results.csv, one row per N and evaluation, and
attacked_return_vs_n.png: mean attacked return with a 95% CI against N, the unattacked return as a
reference line).  By default (``--together``) the N still to train are trained in one program, PPO's
update ``vmap``-ped over the budget (``cpjax.attacks.antagonist.train_budgets``: N x num_envs envs
in one jitted call, each N's run the one it would have alone); ``--no-together`` trains them one
after another.  Training states are resumable; ``--resume`` also skips the N already in results.json
for the same configuration.  The budget is a traced parameter of the attack env, so all N share one
compiled evaluation.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import importlib.util
import io
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import jax

from cpjax.attacks import antagonist as ant_lib
from cpjax.checkpoint import atomic_write_text
from cpjax.cli import parse
from cpjax.plotting import pyplot, save_png

_spec = importlib.util.spec_from_file_location("train_antagonist", Path(__file__).with_name("train_antagonist.py"))
train_antagonist = importlib.util.module_from_spec(_spec)
sys.modules["train_antagonist"] = train_antagonist
_spec.loader.exec_module(train_antagonist)

# Sun et al. (AAAI 2020), "Results of Antagonist Attack" / Fig. 4: the number of attack steps the
# antagonist needs "to reduce the rewards significantly" on each MuJoCo task.
PAPER_STEPS = {"inverted_pendulum": 2, "hopper": 1, "halfcheetah": 5, "walker2d": 3}


@dataclass(frozen=True)
class BudgetsConfig:
    """Train and evaluate antagonists for several budgets N on one env."""

    env: str = field(default="driving", metadata={"help": "environment name"})
    budgets: tuple[int, ...] = field(default=(1, 2, 3, 4, 5), metadata={"help": "the N to train"})
    mode: Literal["force", "perturb"] = field(default="force", metadata={"help": "training mode"})
    total_steps: int = field(default=0, metadata={"help": "env steps per N (0: the preset's)"})
    victim: str = field(default="", metadata={"help": "victim checkpoint (default: the shipped one)"})
    seed: int = field(default=0, metadata={"help": "training seed"})
    set: tuple[str, ...] = field(default=(), metadata={"help": "PPO config overrides key=value"})
    init_attack_logit: float = field(default=0.0, metadata={"help": "initial attack logit of the Bernoulli head (0: p = 0.5; -4.6: p = 0.01)"})
    eval_seeds: int = field(default=20, metadata={"help": "evaluation episodes per N"})
    eval_steps: int = field(default=0, metadata={"help": "evaluation episode length (0: the env's)"})
    cw_steps: int = field(default=60, metadata={"help": "C&W Adam steps per round (evaluation)"})
    cw_search: int = field(default=4, metadata={"help": "C&W binary-search rounds (evaluation)"})
    out: str = field(default="results/antagonist", metadata={"help": "results folder (an <env> subfolder is made)"})
    checkpoints: str = field(default="", metadata={"help": "antagonist checkpoint folder (default: cpjax/checkpoints/<env>)"})
    run_dir: str = field(default="runs", metadata={"help": "resumable training states"})
    resume: bool = field(default=False, metadata={"help": "resume training states and skip finished N"})
    progress: bool = field(default=True, metadata={"help": "progress bars"})
    log_every: int = field(default=0, metadata={"help": "print a progress line every k jitted calls (0: never)"})
    max_minutes: float = field(default=0.0, metadata={"help": "stop training (then evaluate what was trained) after this many minutes of wall time; 0: no limit"})
    evaluate: bool = field(default=True, metadata={"help": "evaluate after training (--no-evaluate: train and save the antagonists only; evaluate them later with --eval-only)"})
    eval_only: bool = field(default=False, metadata={"help": "no training: evaluate the antagonists already saved in --checkpoints"})
    together: bool = field(default=True, metadata={"help": "train all remaining N in one vmapped program (off: one after another)"})

    def __post_init__(self):
        if not self.budgets or min(self.budgets) < 1:
            raise ValueError(f"--budgets must be a non-empty list of ints >= 1, got {self.budgets}")
        object.__setattr__(self, "budgets", tuple(sorted(set(self.budgets))))

    def key(self) -> str:
        """Hash of what changes the results (not budgets, resume, progress or output folders)."""
        d = {k: v for k, v in dataclasses.asdict(self).items()
             if k not in ("budgets", "resume", "progress", "log_every", "out", "run_dir", "checkpoints", "together",
                          "max_minutes", "evaluate", "eval_only")}
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


def train_config(cfg: BudgetsConfig, n: int):
    C = train_antagonist.TrainAntagonistConfig
    ckpt_dir = cfg.checkpoints or str(Path(train_antagonist.zoo.CHECKPOINTS) / cfg.env)
    return C(env=cfg.env, budget=n, mode=cfg.mode, total_steps=cfg.total_steps, victim=cfg.victim, seed=cfg.seed,
             set=cfg.set, init_attack_logit=cfg.init_attack_logit, out=str(Path(ckpt_dir) / f"antagonist_n{n}"),
             run_dir=cfg.run_dir, resume=cfg.resume,
             eval_seeds=cfg.eval_seeds, eval_steps=cfg.eval_steps, cw_steps=cfg.cw_steps, cw_search=cfg.cw_search,
             progress=cfg.progress, log_every=cfg.log_every)


def rows_of(per_n: dict) -> list[dict]:
    rows = []
    for n, r in sorted(per_n.items(), key=lambda kv: int(kv[0])):
        for kind in ("force", "cw"):
            e = r["evaluation"][kind]
            rows.append({
                "budget": int(n), "evaluation": kind, "return_mean": e["return_mean"], "return_ci95": e["return_ci95"],
                "attacked_mean": e["attacked_mean"], "crashed": e["crashed"], "episodes": e["episodes"],
                "perturb_success_rate": e["perturb_success_rate"], "l2_mean": e["l2_mean"],
                "natural_return_mean": r["evaluation"]["natural"]["return_mean"],
                "env_steps": r["env_steps"], "train_wall_s": r["train_wall_s_this_run"],
            })
    return rows


def plot(result: dict, path: Path) -> None:
    """Mean attacked return (95% CI) vs N, force and C&W, with the unattacked return."""
    plt = pyplot()

    rows = result["rows"]
    if not rows:
        return
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for kind, label, m in (("force", "attacked return (a' imposed)", "o"), ("cw", "attacked return (C&W)", "s")):
        rs = [r for r in rows if r["evaluation"] == kind]
        ax.errorbar([r["budget"] for r in rs], [r["return_mean"] for r in rs], yerr=[r["return_ci95"] for r in rs],
                    marker=m, capsize=3, label=label)
    if result.get("natural") is not None:
        nat = result["natural"]
        ax.axhline(nat["return_mean"], color="gray", ls="--", label="unattacked return")
        ax.axhspan(nat["return_mean"] - nat["return_ci95"], nat["return_mean"] + nat["return_ci95"], color="gray", alpha=0.15)
    paper = result.get("paper_steps")
    if paper is not None:
        ax.axvline(paper, color="C3", ls=":", label=f"paper: {paper} step(s) suffice")
    ax.set_xlabel("attack budget N (steps per episode)")
    ax.set_ylabel(f"victim return (mean, 95% CI, {result['config']['eval_seeds']} seeds)")
    ax.set_xticks(sorted({r["budget"] for r in rows}))
    ax.set_title(f"Antagonist attack on {result['env']} (trained in {result['config']['mode']} mode)")
    ax.legend(fontsize=8, loc="best")
    save_png(fig, path)


def load_trained(tcfg, prep) -> "train_antagonist.Trained":
    """A saved antagonist (``tcfg.out``) as ``Trained``, for ``--eval-only``."""
    antagonist, params, manifest = ant_lib.load_antagonist(tcfg.out, prep.env)
    if int(params.budget) != tcfg.budget:
        raise ValueError(f"{tcfg.out} holds an antagonist for N={int(params.budget)}, not N={tcfg.budget}")
    manifest = {k: v for k, v in manifest.items() if k not in ("kind", "antagonist", "budget", "evaluation")}
    return train_antagonist.Trained(antagonist, params, tcfg.out, manifest)


def evaluate_all(cfg: BudgetsConfig, prep, trained: list, todo: list[int], say) -> list[dict]:
    """Evaluate every trained antagonist: the unattacked victim once (it does not depend on N), then all
    N at once with a' imposed and with C&W in the loop (``evaluate_budgets``); saves each antagonist
    with its evaluation and returns the summaries, in the order of ``todo``."""
    env, kw = prep.env, dict(seeds=cfg.eval_seeds, max_steps=prep.max_steps)
    stacked = ant_lib.stack_params([t.params for t in trained])
    t1 = time.time()
    m0, _ = ant_lib.evaluate(trained[0].antagonist, trained[0].params, env, env.default_params, prep.policy,
                             prep.vparams, budget=0, **kw)
    natural = ant_lib.summarize(m0)
    say(f"evaluation natural: return {natural['return_mean']:.1f}, {time.time() - t1:.1f} s (with compile)")
    per_kind = {}
    for kind, pkw in (("force", {}), ("cw", dict(perturbation=prep.eval_cw, perturb_hyper=prep.hyper))):
        t2 = time.time()
        m = ant_lib.evaluate_budgets(trained[0].antagonist, stacked, env, env.default_params, prep.policy,
                                     prep.vparams, **kw, **pkw)
        per_kind[kind] = [ant_lib.summarize(jax.tree_util.tree_map(lambda x: x[i], m)) for i in range(len(todo))]
        say(f"evaluation {kind}, N={todo} at once: returns "
            f"{[round(e['return_mean'], 1) for e in per_kind[kind]]}, {time.time() - t2:.1f} s (with compile)")
    eval_wall = time.time() - t1
    return [train_antagonist.conclude(train_config(cfg, n), prep, t, natural, per_kind["force"][i], per_kind["cw"][i],
                                      eval_wall)
            for i, (n, t) in enumerate(zip(todo, trained))]


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(BudgetsConfig, argv)
    out = Path(cfg.out) / cfg.env
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.json"
    prev = json.loads(path.read_text()) if (cfg.resume and path.exists()) else None
    if prev is not None and prev.get("config_key") != cfg.key():
        prev = None  # another configuration: start afresh
    per_n: dict[str, dict] = dict(prev["per_budget"]) if prev else {}
    setup = train_antagonist.load_setup(train_config(cfg, cfg.budgets[0]))
    command = "python experiments/antagonist_budgets.py " + " ".join(argv if argv is not None else sys.argv[1:])

    def save() -> dict:
        natural = next(iter(per_n.values()))["evaluation"]["natural"] if per_n else None
        result = {
            "env": cfg.env, "config": dataclasses.asdict(cfg), "config_key": cfg.key(), "command": command.strip(),
            "victim": setup[3], "victim_algo": setup[4].get("algo"), "device": jax.devices()[0].device_kind,
            "natural": natural, "rows": rows_of(per_n), "per_budget": per_n,
            "paper_steps": PAPER_STEPS.get(cfg.env),
            "paper_note": "Sun et al. AAAI 2020, 'Results of Antagonist Attack' (Fig. 4): attack steps the antagonist "
                          "needs to reduce the rewards significantly: InvertedPendulum 2, Hopper 1, HalfCheetah 5, "
                          "Walker2d 3 (antagonists trained for 8M frames).",
            "paper_steps_all": PAPER_STEPS,
        }
        atomic_write_text(path, json.dumps(result, indent=1) + "\n")
        buf = io.StringIO()
        if result["rows"]:
            w = csv.DictWriter(buf, fieldnames=list(result["rows"][0].keys()))
            w.writeheader()
            w.writerows(result["rows"])
        atomic_write_text(out / "results.csv", buf.getvalue())
        return result

    def record(n: int, s: dict) -> None:
        per_n[str(n)] = dict(s)
        save()
        print(json.dumps({"budget": n, "natural": s["natural_return"], "force": s["force_return"], "cw": s["cw_return"],
                          "cw_attacked": s["cw_attacked_mean"]}), flush=True)

    todo = [n for n in cfg.budgets if str(n) not in per_n]
    if not cfg.together and (cfg.eval_only or not cfg.evaluate):
        raise ValueError("--eval-only and --no-evaluate go with --together (the default)")
    trained, prep = [], None
    if todo and cfg.eval_only:
        prep = train_antagonist.prepare(train_config(cfg, todo[0]), setup)
        say = lambda msg: print(f"[antagonists {cfg.env}] {msg}", flush=True)  # noqa: E731
        trained = [load_trained(train_config(cfg, n), prep) for n in todo]
    elif todo and cfg.together:
        # one PPO run per N, all inside one vmapped jitted update (cpjax.attacks.antagonist.train_budgets)
        tcfg0 = train_config(cfg, todo[0])
        prep = train_antagonist.prepare(tcfg0, setup)
        name = f"antagonist_{cfg.env}_n{'-'.join(map(str, todo))}_{cfg.mode}_s{cfg.seed}"
        log, say = train_antagonist.logger(tcfg0, name, keys=tuple(f"last_return/n{n}" for n in todo))
        ckpt = Path(cfg.run_dir) / name
        t0 = time.time()

        def on_call(state, row) -> bool:  # True stops training at the wall-clock limit
            log(state, row)
            return bool(cfg.max_minutes) and time.time() - t0 > 60.0 * cfg.max_minutes

        trainer, state, history = ant_lib.train_budgets(
            prep.pcfg, prep.aenv, prep.aparams, todo, checkpoint_path=ckpt, checkpoint_every=tcfg0.checkpoint_every,
            resume=cfg.resume, progress=cfg.progress, on_call=on_call, init_attack_logit=cfg.init_attack_logit,
        )
        wall = time.time() - t0
        say(f"trained N={todo} together: {int(state.iteration[0]) * prep.pcfg.steps_per_iter} env steps each, {wall:.1f} s")
        trained = [
            train_antagonist.export_and_save(train_config(cfg, n), prep, trainer, ant_lib.budget_slice(state, i), history,
                                             wall, f"{command.strip()}  [budget {n}; N={todo} trained together]", ckpt,
                                             budget_key=f"/n{n}")
            for i, n in enumerate(todo)
        ]
    else:
        for n in todo:
            s = train_antagonist.run(train_config(cfg, n), setup=setup, command=f"{command.strip()}  [budget {n}]")
            record(n, s)
    if trained and cfg.evaluate:
        for n, s in zip(todo, evaluate_all(cfg, prep, trained, todo, say)):
            record(n, s)
    elif trained:
        print(f"--no-evaluate: saved {[t.out for t in trained]}; evaluate with --eval-only", flush=True)
    result = save()
    plot(result, out / "attacked_return_vs_n.png")
    print(json.dumps({"out": str(out), "natural": (result["natural"] or {}).get("return_mean"),
                      "rows": [{k: r[k] for k in ("budget", "evaluation", "return_mean", "return_ci95", "attacked_mean")}
                               for r in result["rows"]]}, indent=1))
    return result


if __name__ == "__main__":
    main()
