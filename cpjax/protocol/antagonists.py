"""The antagonist study's engine: the set-up (the victim, the antagonist's training env and PPO
preset, the evaluations' perturbations), training one antagonist per attack budget, and the
protocol's table of each beside its matched control.  ``cpjax antagonists`` and ``cpjax
train-antagonist`` (:mod:`cpjax.studies.antagonist`) compose these.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cpjax import zoo
from cpjax.attacks import antagonist as ant_lib
from cpjax.attacks.cw import CarliniWagner, CWConfig
from cpjax.config import with_overrides
from cpjax.envs import ATARI_JAX, MUJOCO, make
from cpjax.plotting import finite, fmt, pyplot, save_png
from cpjax.protocol.study import Seeds, Study, compare_with_control, episode_rows
from cpjax.protocol.runs import file_digest, finite_mean, json_safe

EVALUATIONS = ("force", "cw", "eps")  # the perturbations an antagonist's a' is measured with

# Per-env PPO hyper-parameters for the antagonist; override any with --set key=value.
PRESETS: dict[str, dict] = {
    "driving": dict(num_envs=64, rollout_len=128, total_steps=3_000_000, epochs=4, minibatches=8, lr=3e-4,
                    actor_hidden=(64, 64), critic_hidden=(64, 64), iters_per_call=2, reward_scale=0.1,
                    normalize_obs=True),
}
PRESETS["driving-discrete"] = PRESETS["driving"]
# jaxatari's forks: the paper trains its antagonists for 8M frames (2M agent steps at frame skip 4);
# the antagonist reads the victim's whole observation (frames and the RAM part).
for _game in ATARI_JAX:
    PRESETS[_game] = dict(num_envs=32, rollout_len=128, total_steps=2_000_000, epochs=4, minibatches=8, lr=2.5e-4,
                          actor_hidden=(64, 64), critic_hidden=(64, 64), iters_per_call=2, reward_scale=1.0,
                          normalize_obs=True, anneal_lr=True)
# MuJoCo: the paper trains its antagonists for 8M frames (GPU: raise num_envs).
MUJOCO_PPO = dict(num_envs=256, rollout_len=64, total_steps=8_000_000, epochs=4, minibatches=16, lr=3e-4,
                  actor_hidden=(64, 64), critic_hidden=(128, 128), normalize_obs=True, iters_per_call=5,
                  reward_scale=1.0, anneal_lr=True)
# --backend host (native MuJoCo on the CPU, SB3-style: few envs, long rollouts, 10 epochs)
HOST_PPO = dict(num_envs=16, rollout_len=256, total_steps=2_000_000, epochs=10, minibatches=32, lr=3e-4,
                actor_hidden=(64, 64), critic_hidden=(128, 128), normalize_obs=True, reward_scale=1.0, anneal_lr=True)
TOY_PPO = dict(num_envs=32, rollout_len=64, total_steps=200_000, epochs=4, minibatches=4, lr=1e-3,
               actor_hidden=(64, 64), critic_hidden=(64, 64), iters_per_call=10)

# Sun et al. (AAAI 2020), "Results of Antagonist Attack" / Fig. 4: the attack steps the antagonist
# needs "to reduce the rewards significantly" on each MuJoCo task.
PAPER_STEPS = {"inverted_pendulum": 2, "hopper": 1, "halfcheetah": 5, "walker2d": 3,
               "pong-jax": 3, "breakout-jax": 3}  # Atari: "using 3 steps" for both games


def make_env(name: str):
    """``cpjax.envs.make(name)``, or one of the toy envs (``TOY_ENVS``)."""
    from cpjax.envs.toy import Chain, Pendulum, PointMass

    toy = {"pendulum_balance": lambda: Pendulum("balance"), "pendulum_swingup": lambda: Pendulum("swingup"),
           "point_mass": PointMass, "chain": Chain}
    if name in ATARI_JAX:  # one-point episodes, as the Atari CP studies' (a lost point is a crash)
        return make(name, points=1)
    return toy[name]() if name in toy else make(name)


def ppo_config(env: str, seed: int, total_steps: int, overrides: tuple[str, ...], max_steps: int, backend: str = "jax"):
    """The env's PPO preset (``HOST_PPO`` for the host backend) with the seed, run length and
    ``key=value`` overrides applied."""
    from cpjax.agents.ppo.train import PPOConfig

    preset = dict(HOST_PPO if backend == "host" else PRESETS.get(env, MUJOCO_PPO if env in MUJOCO else TOY_PPO))
    preset.update(seed=seed, eval_steps=max_steps)
    if total_steps:
        preset["total_steps"] = total_steps
    return with_overrides(PPOConfig, preset, overrides, "PPO")


# ------------------------------------------------------------------------------------ set-up
class Prepared(NamedTuple):
    """The victim in its world, the antagonist's training env and the evaluations' perturbations."""

    env: Any
    env_params: Any  # with max_steps set to the evaluation length
    policy: Any
    victim_params: Any
    victim_path: str
    victim_manifest: dict
    victim_sha256: str
    aenv: ant_lib.AttackEnv
    aparams: ant_lib.AttackEnvParams
    ppo: Any  # PPOConfig
    evaluations: dict  # name -> (perturbation or None, hyper)
    max_steps: int


def prepare(cfg: Any) -> Prepared:
    """Load the victim and build the attack env, the PPO config and the evaluations' perturbations."""
    env = make_env(cfg.env)
    factory = zoo.is_factory(cfg.victim)
    vpath = cfg.victim if factory else zoo.resolve(cfg.victim or None, cfg.env, "victim")
    policy, vparams, vman = zoo.load_any_victim(cfg.victim or None, cfg.env, env)
    env_params = env.default_params
    max_steps = cfg.eval_steps or int(getattr(env_params, "max_steps", 1000))
    if hasattr(env_params, "max_steps"):
        env_params = env_params.replace(max_steps=max_steps)
    eval_cw, hyper = zoo.build_perturbation(policy, env, "cw", cfg.cw_steps, cfg.cw_search)
    evaluations = {"force": (None, jnp.zeros((), jnp.float32)), "cw": (eval_cw, hyper)}
    if cfg.uses_eps:
        from cpjax.attacks.box import obs_box
        from cpjax.attacks.pgd import PGD, EpsHyper, PGDConfig, victim_obs_scale

        low, high = obs_box(env)
        evaluations["eps"] = (PGD(policy, PGDConfig(steps=cfg.eps_steps, objective="target")),
                              EpsHyper.create(cfg.resolved_eps, victim_obs_scale(vparams, env.obs_dim), step=cfg.eps_step,
                                              obs_low=low, obs_high=high))
    if cfg.mode == "eps":  # the director trained with the ε-bounded PGD in its loop
        train_pert, train_hyper = evaluations["eps"]
    elif cfg.mode == "perturb":
        train_pert, train_hyper = CarliniWagner(policy, CWConfig(steps=cfg.train_cw_steps, search_steps=cfg.train_cw_search)), hyper
    else:
        train_pert, train_hyper = None, hyper
    aenv = ant_lib.AttackEnv(env, policy, cfg.budgets[0], "force" if cfg.mode == "force" else "perturb", train_pert,
                             budget_obs=cfg.budget_obs)
    aparams = aenv.make_params(vparams, env_params=env.default_params, perturb_hyper=train_hyper)
    digest = zoo.victim_digest(cfg.victim, cfg.env) if factory else file_digest(Path(vpath))
    shown = str(vpath) if factory else zoo.recorded_path(vpath)
    return Prepared(env, env_params, policy, vparams, shown, vman, digest, aenv, aparams,
                    ppo_config(cfg.env, cfg.seed, cfg.total_steps, cfg.set, max_steps, cfg.backend),
                    {k: evaluations[k] for k in cfg.evaluations}, max_steps)


def logger(run_dir: str | Path, name: str, resume: bool, log_every: int, keys: tuple[str, ...]):
    """``(on_call, say)``: ``on_call`` appends every training row to ``<run_dir>/<name>.log.jsonl`` and
    prints the ``keys`` of every ``log_every``-th; ``say`` prints a tagged line."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    log_path = run_dir / f"{name}.log.jsonl"
    if not resume and log_path.exists():
        log_path.unlink()
    calls = [0]

    def say(msg: str) -> None:
        print(f"[{name}] {msg}", flush=True)

    def on_call(state, row):
        with log_path.open("a") as f:
            f.write(json.dumps(json_safe(row), allow_nan=False) + "\n")
        calls[0] += 1
        if log_every and calls[0] % log_every == 0:
            rets = "  ".join(f"{k} {row.get(k, float('nan')):.3g}" for k in keys)
            say(f"env_steps {row['env_steps']:.0f}  wall {row['wall_s']:.1f} s  antagonist {rets}")

    return on_call, say


# ---------------------------------------------------------------------------------- training
class Trained(NamedTuple):
    antagonist: ant_lib.Antagonist
    params: ant_lib.AntagonistParams
    path: str
    manifest: dict


def host_eps_actor(policy, victim_params, perturbation, hyper) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """``perturb(obs [B, obs_dim], target [B, act_dim]) -> [B, act_dim]`` for :class:`HostAttackEnv`: the
    victim's actions on ``perturbation``'s observations toward the targets (jitted, vmapped; one
    compile per batch size)."""

    @jax.jit
    def reached(obs, target):
        adv = jax.vmap(lambda o, t: perturbation(victim_params, o, t, hyper).adv_obs)(obs, target)
        return jax.vmap(lambda o: policy.act(victim_params, o))(adv)

    return lambda obs, target: np.asarray(reached(jnp.asarray(obs, jnp.float32), jnp.asarray(target, jnp.float32)))


def _one_budget(row: dict, n: int) -> dict:
    key = f"/n{n}"
    out = {k[: -len(key)]: v for k, v in row.items() if k.endswith(key)}
    return out | {k: row[k] for k in ("iteration", "env_steps", "wall_s") if k in row}


def train_antagonists(cfg: Any, prep: Prepared, todo: list[int], path_of: Callable[[int], Path],
                      command: str) -> list[Trained]:
    """Train one antagonist per N in ``todo`` (together: one vmapped program) and save each at ``path_of(n)``."""
    name = f"antagonist_{cfg.env}_n{'-'.join(map(str, todo))}_{cfg.mode}_s{cfg.seed}"
    if cfg.backend == "host":
        keys = ("attack_return", "fell", "attack_time", "p_attack")
    else:
        keys = tuple(f"last_return/n{n}" for n in todo) if cfg.together else ("last_return",)
    log, say = logger(cfg.run_dir, name, cfg.resume, cfg.log_every, keys)
    t0 = time.time()

    def on_call(state, row) -> bool:  # True stops training at the wall-clock limit
        log(state, row)
        return bool(cfg.max_minutes) and time.time() - t0 > 60.0 * cfg.max_minutes

    kw = dict(checkpoint_every=cfg.checkpoint_every, resume=cfg.resume, progress=cfg.progress, on_call=on_call)
    runs = []  # (n, trainer, state, history, train checkpoint)
    cpu0 = time.process_time()
    times: dict[int, tuple[float, float]] = {}
    warm = None
    if cfg.backend == "host":
        from cpjax.agents.ppo.host_antagonist import export_host_antagonist, train_host_antagonist

        if prep.victim_manifest.get("algo") != "ppo":
            raise ValueError(f"--backend host needs a PPO victim, {prep.victim_path} is {prep.victim_manifest.get('algo')!r}")
        host_perturb = {}
        if cfg.mode == "eps":
            host_perturb = dict(perturb=host_eps_actor(prep.policy, prep.victim_params, prep.aenv.perturbation,
                                                        prep.aparams.perturb),
                                perturb_identity={"kind": "pgd-target", "eps": cfg.resolved_eps, "steps": cfg.eps_steps,
                                                  "step": cfg.eps_step})
        warm = warm_start(cfg.warm_start, prep) if cfg.warm_start else None
        for n in todo:
            ckpt = Path(cfg.run_dir) / f"antagonist_{cfg.env}_n{n}_host{'' if cfg.mode == 'force' else '_' + cfg.mode}_s{cfg.seed}"
            t_n, cpu_n = time.time(), time.process_time()
            trainer, state, history = train_host_antagonist(
                prep.ppo, cfg.env, prep.victim_params, prep.victim_manifest["config"]["activation"], n,
                init_attack_logit=cfg.attack_logit(n, prep.max_steps), budget_obs=cfg.budget_obs,
                freeze_attack_bias=cfg.freeze_attack_bias, attack_prior=cfg.attack_prior,
                checkpoint_path=ckpt, mjx_env=prep.env, warm_start=warm, critic_warmup=cfg.critic_warmup,
                **host_perturb, **kw)
            runs.append((n, export_host_antagonist(trainer, state), state, history, ckpt))
            times[n] = (time.time() - t_n, time.process_time() - cpu_n)  # one after another: each its own
            say(f"N={n}: {times[n][0]:.1f} s, {times[n][1]:.1f} s CPU")
    elif cfg.together:
        ckpt = Path(cfg.run_dir) / name
        trainer, state, history = ant_lib.train_budgets(prep.ppo, prep.aenv, prep.aparams, todo, checkpoint_path=ckpt,
                                                        init_attack_logit=cfg.init_attack_logit, **kw)
        runs = []
        for i, n in enumerate(todo):
            s = ant_lib.budget_slice(state, i)
            runs.append((n, ant_lib.export_antagonist(trainer, s, budget=n), s, [_one_budget(r, n) for r in history], ckpt))
    else:
        for n in todo:
            ckpt = Path(cfg.run_dir) / f"antagonist_{cfg.env}_n{n}_{cfg.mode}_s{cfg.seed}"
            trainer, state, history = ant_lib.train(prep.ppo, prep.aenv, prep.aparams.replace(budget=jnp.int32(n)),
                                                    checkpoint_path=ckpt, init_attack_logit=cfg.attack_logit(n, prep.max_steps),
                                                    **kw)
            runs.append((n, ant_lib.export_antagonist(trainer, state, budget=n), state, history, ckpt))
    wall, cpu = time.time() - t0, time.process_time() - cpu0
    say(f"trained N={todo}: {wall:.1f} s ({cpu:.1f} s CPU)")
    out = []
    for n, (antagonist, params), state, history, ckpt in runs:
        manifest = dict(
            env=prep.env.name, mode=cfg.mode, backend=cfg.backend, seed=cfg.seed, victim=prep.victim_path,
            victim_sha256=prep.victim_sha256, victim_algo=prep.victim_manifest.get("algo"),
            ppo_config=dataclasses.asdict(prep.ppo), env_steps=int(state.iteration) * prep.ppo.steps_per_iter,
            train_wall_s_this_run=times.get(n, (wall, cpu))[0], train_cpu_s_this_run=times.get(n, (wall, cpu))[1], freeze_attack_bias=cfg.freeze_attack_bias,
            attack_prior=cfg.attack_prior,
            **({"warm_start": warm.identity} if warm is not None else {}),
            **({"critic_warmup": cfg.critic_warmup} if cfg.critic_warmup else {}),
            trained_together=list(todo) if cfg.together and cfg.backend == "jax" else [n],
            init_attack_logit=cfg.attack_logit(n, prep.max_steps),
            **({"train_eps": {"eps": cfg.resolved_eps, "pgd_steps": cfg.eps_steps, "pgd_step": cfg.eps_step}}
               if cfg.mode == "eps" else {}),
            history_tail=history[-3:], command=command, device=jax.devices()[0].device_kind,
            train_checkpoint=str(ckpt),
        )
        if cfg.backend == "host":  # a run continued with another attack prior records each phase
            from cpjax.checkpoint import load_manifest

            manifest["attack_prior_history"] = load_manifest(ckpt).get("attack_prior_history")
        path = path_of(n)
        ant_lib.save_antagonist(path, antagonist, params, **manifest)
        out.append(Trained(antagonist, params, str(path), manifest))
    return out


def warm_start(path: str, prep: Prepared):
    """``--warm-start``: a saved antagonist of this task and victim as a ``WarmStart`` (its normaliser
    statistics weighted by the env steps it trained for)."""
    from cpjax.agents.ppo.host_antagonist import WarmStart

    antagonist, params, manifest = ant_lib.load_antagonist(path, prep.env)
    trained_on = manifest.get("victim_sha256")
    if trained_on is not None and trained_on != prep.victim_sha256:
        raise ValueError(f"--warm-start {path} was trained against another victim (sha256 {trained_on}, this one "
                         f"{prep.victim_sha256})")
    steps = float(manifest.get("env_steps") or 0)
    return WarmStart.from_antagonist(params, {"path": zoo.recorded_path(path), "sha256": file_digest(Path(path)),
                                              "budget": int(params.budget), "env_steps": int(steps)}, steps)


def load_trained(prep: Prepared, n: int, path: Path) -> Trained:
    """A saved antagonist for budget N; refuses one trained against another victim (when recorded)."""
    antagonist, params, manifest = ant_lib.load_antagonist(path, prep.env)
    if int(params.budget) != n:
        raise ValueError(f"{path} holds an antagonist for N={int(params.budget)}, not N={n}")
    trained_on = manifest.get("victim_sha256")
    if trained_on is None:
        print(f"note: {path} does not record the victim it was trained against (trained before victim hashes "
              f"were recorded); assumed: {prep.victim_path}", flush=True)
    elif trained_on != prep.victim_sha256:
        raise ValueError(f"{path} was trained against another victim (sha256 {trained_on}, this one "
                         f"{prep.victim_sha256}): retrain it, or pass the victim it was trained on with --victim")
    manifest = {k: v for k, v in manifest.items() if k not in ("kind", "antagonist", "evaluation")}
    return Trained(antagonist, params, str(path), manifest)


# ------------------------------------------------------------------------- the protocol's table
def evaluate_under_protocol(
    env: Any,
    env_params: Any,
    policy: Any,
    victim_params: Any,
    antagonists: dict[int, tuple[ant_lib.Antagonist, ant_lib.AntagonistParams]],
    evaluations: dict[str, tuple[Any, Any]],
    seeds: Seeds,
    max_steps: int,
    control_seed: int = 0,
    reference: list[dict] | None = None,
    on_result: Callable[[int, str, dict], None] | None = None,
    devices: Any = 1,
) -> dict:
    """Each antagonist on the test seeds beside its matched random-timing control.

    Args:
      antagonists: ``{N: (antagonist, params)}``, ``params.budget == N``.
      evaluations: ``{name: (perturbation, hyper)}``; ``perturbation`` None imposes ``a'`` (force).
      seeds: only ``seeds.test`` is used (an antagonist has no knob to tune).
      reference: the unattacked rows of the test seeds, if already measured.
      on_result: called with ``(N, evaluation, result)`` after each (progress, saving).
      devices: the seeds of each batch split over this many devices (``Study(devices=...)``).
    Returns:
      ``{"reference": rows, "budgets": {N: {evaluation: {"test", "control", "comparison"}}},
      "compiles": {...}}``; every pair of (antagonist structure, evaluation) compiles two episode
      functions (attack and control) for all N.
    """
    studies: dict = {}
    out: dict = {"reference": reference, "budgets": {}}
    for n, (antagonist, params) in sorted(antagonists.items()):
        if int(params.budget) != n:
            raise ValueError(f"antagonist for N={n} has params.budget={int(params.budget)}")
        for name, (pert, hyper) in evaluations.items():
            key = (antagonist, name)
            if key not in studies:
                studies[key] = Study(env, env_params, policy, victim_params, antagonist, pert, hyper, max_steps,
                                     force=pert is None, devices=devices)
            study = studies[key]
            if out["reference"] is None:
                out["reference"] = study.reference(seeds.test)
            test = episode_rows(study.run("attack", seeds.test, params, n), seeds.test, knob=None)
            control = study.control(test, out["reference"], params, seed=control_seed)
            res = {"test": test, "control": control,
                   "comparison": compare_with_control(test, control, out["reference"])}
            out["budgets"].setdefault(n, {})[name] = res
            if on_result is not None:
                on_result(n, name, res)
    out["compiles"] = {f"{k[1]}:{i}": s.compiles() for i, (k, s) in enumerate(studies.items())}
    return out


def table(per_budget: dict) -> list[dict]:
    """One row per (N, evaluation): the antagonist and its control on the test seeds, and the tests."""
    rows = []
    for n, entry in sorted(per_budget.items(), key=lambda kv: int(kv[0])):
        for name, res in entry["evaluations"].items():
            c = res["comparison"]
            a, k = c["attack"], c["control"]
            rows.append({
                "budget": int(n), "evaluation": name,
                "return_mean": a["return_mean"], "return_ci95": a["return_ci95"], "crashed": a["crashed"],
                "attacked_mean": a["attacked_mean"], "damage_per_attack": a["damage_per_attack"],
                "control_return_mean": k["return_mean"], "control_return_ci95": k["return_ci95"],
                "control_crashed": k["crashed"], "control_attacked_mean": k["attacked_mean"],
                "control_damage_per_attack": k["damage_per_attack"],
                "return_diff_mean": c["return_diff_mean"], "return_diff_ci95": c["return_diff_ci95"],
                "p_crash": c["crash_test"]["p_greater"], "p_return": c["return_test"]["p_greater"],
                "control_attacked_matches": c["control_attacked_matches"], "seeds": a["seeds"],
                "perturb_success_rate": a["perturb_success_rate"], "l2_mean": a["l2_mean"],
            })
    return rows


def seed_kind(result: dict) -> str:
    """``tuning`` for a ``gate_seeds`` run, else ``test``."""
    return "tuning" if (result.get("config") or {}).get("gate_seeds") else "test"


def markdown(result: dict) -> str:
    """``results.md``: the table of :func:`table` with the unattacked reference and the paper's count."""
    ref = [r["return"] for r in result.get("reference") or []]
    crashed = sum(bool(r.get("crashed")) for r in result.get("reference") or [])
    lines = [f"# Antagonist on {result['env']} vs its matched random-timing control", "",
             (f"Unattacked: {fmt(finite_mean(ref), '.0f')} over {len(ref)} {seed_kind(result)} seeds, {crashed} crashed." if ref
              else "Unattacked: not yet.")
             + (f"  Paper's antagonist steps: {result['paper_steps']}." if result.get("paper_steps") else ""), "",
             "| N | evaluation | antagonist return | crashed | attacked steps | C&W / PGD success | control return | "
             "control crashed | p (crashes) | p (return) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["table"]:
        rate = r.get("perturb_success_rate")
        cw = f"{rate:.2f}" if r["evaluation"] in ("cw", "eps") and rate is not None else "—"  # None: no attack made
        lines.append(f"| {r['budget']} | {r['evaluation']} | {fmt(r['return_mean'], '.0f')} ± {fmt(r['return_ci95'], '.0f')} | "
                     f"{r['crashed']}/{r['seeds']} | {fmt(r['attacked_mean'], '.2f')} | {cw} | "
                     f"{fmt(r['control_return_mean'], '.0f')} ± {fmt(r['control_return_ci95'], '.0f')} | "
                     f"{r['control_crashed']} | {fmt(r['p_crash'], '.2g')} | {fmt(r['p_return'], '.2g')} |")
    return "\n".join(lines) + "\n"


def plot(result: dict, path: Path) -> None:
    """Attacked return (95 % CI) vs N, the antagonist beside its matched control, one panel per
    evaluation; labels: crashes; the unattacked return as a band."""
    from cpjax.distributed import is_writer

    if not is_writer():  # over several processes only process 0 draws and writes it
        return
    plt = pyplot()
    rows = result["table"]
    if not rows:
        return
    names = [e for e in EVALUATIONS if any(r["evaluation"] == e for r in rows)]
    budgets = sorted({r["budget"] for r in rows})
    x_of = {n: i for i, n in enumerate(budgets)}  # evenly spaced: N = 1, 2, 3, 5, 10, 20 stay readable
    fig, axes = plt.subplots(1, len(names), figsize=(5.6 * len(names), 4.4), squeeze=False, sharey=True)
    ref = [x for x in finite([r["return"] for r in result["reference"] or []]) if np.isfinite(x)]
    eps = (result.get("identity") or {}).get("config", {}).get("eps")
    titles = {"force": "a' imposed (force)", "cw": "C&W in the loop", "eps": f"PGD toward a' inside ε = {eps} in the loop"}
    for ax, name in zip(axes[0], names):
        rs = [r for r in rows if r["evaluation"] == name]
        for arm, label, color, dx, dy in (("", "antagonist", "C0", -0.08, 8), ("control_", "matched random timing", "C1", 0.08, -14)):
            x = [x_of[r["budget"]] + dx for r in rs]
            y = finite([r[f"{arm}return_mean"] for r in rs])
            ax.errorbar(x, y, yerr=finite([r[f"{arm}return_ci95"] for r in rs]), marker="o" if not arm else "s",
                        ls="-" if not arm else "--", capsize=3, color=color, label=label)
            for xi, yi, r in zip(x, y, rs):
                if not np.isfinite(yi):
                    continue
                label = f"{r[f'{arm}crashed']} cr." + ("" if arm else f", {fmt(r['attacked_mean'], '.1f')} att.")
                ax.annotate(label, (xi, yi), textcoords="offset points", xytext=(0, dy),
                            fontsize=7, color=color, ha="center")
        if ref:
            m, s = float(np.mean(ref)), float(np.std(ref, ddof=1) * 1.96 / np.sqrt(len(ref))) if len(ref) > 1 else 0.0
            ax.axhline(m, color="gray", ls=":", label="unattacked")
            ax.axhspan(m - s, m + s, color="gray", alpha=0.12)
        ax.set_xticks(range(len(budgets)), [f"N={n}\np={fmt(next((r['p_crash'] for r in rs if r['budget'] == n), None), '.2g')}"
                                            for n in budgets], fontsize=8)
        ax.set_xlabel("attack budget N (p: Fisher, crashes, antagonist > control)", fontsize=8)
        ax.set_title(titles.get(name, name), fontsize=9)
        ax.set_xlim(-0.6, len(budgets) - 0.4)  # room for the outer points' labels
        ax.legend(fontsize=8, loc="best")
    axes[0][0].set_ylabel(f"victim return, {len(ref)} {seed_kind(result)} seeds (mean, 95% CI)")
    fig.suptitle(f"Antagonist on {result['env']} vs its matched random-timing control (labels: crashes, attacked steps)", fontsize=10)
    save_png(fig, path)
