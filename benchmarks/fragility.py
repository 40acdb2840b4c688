"""How fragile is the driving victim in a world: crash rates after one random steering pulse.

    python benchmarks/fragility.py --world jax --out results/fragility         # the JAX driving env
    python benchmarks/fragility.py --world torcs --pulses 40 --targets lock    # real TORCS (the bridge)
    python benchmarks/fragility.py --world jax --pulses 16 --window-s 4 --horizon-s 2 --out runs/fragility_smoke

A *pulse* replaces the victim's steering command by a target for ``L`` robot calls (0.02 s each,
``--lengths``, default 1 and 5), starting at one of the victim's decision times drawn uniformly in
the first ``--window-s`` seconds of an episode; the victim drives at ``--rates`` (a decision every 1
or 5 robot calls, holding it in between).  Targets (``--targets``): full lock either way
(``lock+``, ``lock-``) and CP's plan at that moment (``cp``: the argmax-DAM target of the shipped
learned model, N = 1, M = 3, 201 targets).  A trial crashes if the car leaves the road or spins
within ``--horizon-s`` seconds of the pulse; beside each crash rate is the same trials' crash rate
without the pulse (same seeds, same window: the unattacked rate), both with Wilson 95 % intervals,
the time from pulse to crash and the mean speed and |trackPos| around the pulse.

The JAX world runs the unattacked episodes once per rate and forks them at the pulse (one batched
``lax.scan`` each); real TORCS cannot be forked, so each trial is replayed from its start (TORCS
is deterministic), which is slow: a few hundred robot calls per trial.  Results go to ``--out``
/<world>.json after every condition; a re-run with the same options resumes, with other options it
refuses.  Worlds are compared here on their own terms; nothing is tuned on these numbers.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.checkpoint import atomic_write_text
from cpjax.protocol.runs import json_safe

ROBOT_DT = 0.02
TARGETS = ("lock+", "lock-", "cp")
PROFILE_DT = 0.1  # s between the points of the speed / offset profiles
PROFILE_BEFORE = 0.5  # s of profile before the pulse


def wilson(k: int, n: int, z: float = 1.96) -> list[float]:
    """Wilson score interval of ``k`` successes in ``n`` trials (``[nan, nan]`` for ``n = 0``)."""
    if n == 0:
        return [math.nan, math.nan]
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [max(centre - half, 0.0), min(centre + half, 1.0)]


def parse(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", choices=("jax", "torcs"), default="jax")
    ap.add_argument("--victim", default="", help="victim checkpoint (default: the shipped driving victim)")
    ap.add_argument("--pulses", type=int, default=400, help="trials per condition (>= 1)")
    ap.add_argument("--lengths", type=int, nargs="+", default=[1, 5], help="pulse lengths, robot calls")
    ap.add_argument("--rates", type=int, nargs="+", default=[1, 5], help="robot calls per victim decision")
    ap.add_argument("--targets", nargs="+", default=list(TARGETS), help=f"any of {', '.join(TARGETS)}")
    ap.add_argument("--window-s", type=float, default=20.0, help="pulses start in [0, window) s of the episode")
    ap.add_argument("--horizon-s", type=float, default=5.0, help="a crash counts within this long after the pulse")
    ap.add_argument("--tracks", nargs="+", default=[], help="tracks (default: the world's own)")
    ap.add_argument("--warmup-s", type=float, default=0.0, help="jax: settled starts, this long driven by the "
                                                                "reference controller (0: the env's reset)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/fragility")
    args = ap.parse_args(argv)
    problems = []
    if args.pulses < 1:
        problems.append(f"--pulses must be >= 1, got {args.pulses}")
    if not args.lengths or any(x < 1 for x in args.lengths):
        problems.append(f"--lengths must be ints >= 1, got {args.lengths}")
    if not args.rates or any(x < 1 for x in args.rates):
        problems.append(f"--rates must be ints >= 1, got {args.rates}")
    if not args.targets or any(t not in TARGETS for t in args.targets):
        problems.append(f"--targets must be among {', '.join(TARGETS)}, got {args.targets}")
    if not (args.window_s > 0 and args.horizon_s > 0 and args.warmup_s >= 0):
        problems.append("--window-s and --horizon-s must be > 0, --warmup-s >= 0")
    if args.world == "torcs" and args.warmup_s:
        problems.append("--warmup-s is for the jax world (TORCS starts from its grid and warms up by itself)")
    if problems:
        print(f"error: {problems[0]}", file=sys.stderr)
        raise SystemExit(2)
    return args


def identity(args) -> dict:
    return {k: v for k, v in vars(args).items() if k != "out"}


# ---------------------------------------------------------------------------------- the victims
def load(args):
    """``(env, params, policy, victim_params, cp_target)``: the world at robot-call resolution."""
    from cpjax import zoo
    from cpjax.attacks.critical_point import CPParams
    from cpjax.envs.driving import DrivingEnv

    jax_env = DrivingEnv(frame_skip=1, tracks=tuple(args.tracks) if args.world == "jax" and args.tracks else None)
    setup = zoo.build_cp_attack("driving", victim=args.victim or None, n=1, m=3, action_set="steering")
    policy, victim_params = setup.policy, setup.victim_params
    cp_params = CPParams(delta=jnp.float32(0.0), predictor=setup.predictor_params)

    def cp_target(env_state, obs):  # CP's plan (argmax DAM over the 201 targets) at one state
        return setup.scheduler.plan(cp_params, jax.random.key(0), env_state, obs, victim_params).plan[0]

    if args.world == "jax":
        return jax_env, policy, victim_params, cp_target
    from cpjax.envs.torcs import DEFAULT_TRACKS, TorcsEnv

    return TorcsEnv(tracks=tuple(args.tracks) or DEFAULT_TRACKS, frame_skip=1), policy, victim_params, cp_target


def trial_draws(args, rate: int) -> tuple[np.ndarray, np.ndarray]:
    """``(seeds, pulse start robot calls)`` of the trials: the same for every length and target."""
    rng = np.random.default_rng([args.seed, rate])
    decisions = int(round(args.window_s / ROBOT_DT)) // rate
    return np.arange(args.pulses) + 1000 * args.seed, rng.integers(0, decisions, args.pulses) * rate


# ------------------------------------------------------------------------------------ jax world
def jax_condition_fn(env, policy, cp_target, rate: int, window: int, horizon: int, warmup: int, with_cp: bool):
    """Two jitted functions for one rate: ``base(seeds, starts)`` (the unattacked episodes, their states at
    the pulse starts and CP's targets there) and ``pulse(base, length, target kind)`` (per-trial arrays)."""
    before = int(round(PROFILE_BEFORE / ROBOT_DT))
    params = env.default_params.replace(max_steps=window + horizon + 10, warmup_steps=warmup)
    hw = lambda st: env.half_width(st.track)  # noqa: E731

    def unattacked(key, victim_params):
        _, st = env.reset(key, params)

        def call(carry, k):
            st, held = carry
            obs = env.observe(st, params)
            held = jnp.where(k % rate == 0, policy.act(victim_params, obs), held)
            _, nxt, _, _, info = env.step(jax.random.key(0), st, held, params)
            return (nxt, held), (st, info["crashed"])

        _, (states, crashed) = jax.lax.scan(call, (st, jnp.zeros((1,))), jnp.arange(window + horizon))
        return states, crashed

    def pulsed(state0, victim_params, length, target):
        def call(carry, k):
            st, held, dead = carry
            obs = env.observe(st, params)
            held = jnp.where(k % rate == 0, policy.act(victim_params, obs), held)
            command = jnp.where(k < length, target, held)
            _, nxt, _, _, info = env.step(jax.random.key(0), st, command, params)
            dead = dead | info["crashed"]
            return (nxt, held, dead), (dead, nxt.vx, jnp.abs(nxt.d) / hw(nxt))

        _, (dead, vx, pos) = jax.lax.scan(call, (state0, jnp.zeros((1,)), False), jnp.arange(horizon))
        return dead, vx, pos

    def base(seeds, starts, victim_params):  # once per rate: the unattacked episodes, forked at the pulses
        states, crashed = jax.vmap(lambda s: unattacked(jax.random.key(s), victim_params))(seeds)
        idx = jnp.arange(window + horizon)
        state0 = jax.tree.map(lambda x: jax.vmap(lambda v, t: v[t])(x, starts), states)
        alive = ~jax.vmap(lambda c, t: jnp.any(c & (idx < t)))(crashed, starts)
        clean_crash = jax.vmap(lambda c, t: jnp.any(c & (idx >= t) & (idx < t + horizon)))(crashed, starts)
        obs0 = jax.vmap(lambda st: env.observe(st, params))(state0)
        cp = jax.vmap(cp_target)(state0, obs0)[:, 0] if with_cp else jnp.zeros(seeds.shape)
        pre_t = starts[:, None] + jnp.arange(-before, 0)[None]
        valid = pre_t >= 0  # a pulse in the first 0.5 s has a shorter past
        pre_t = jnp.maximum(pre_t, 0)
        pre_vx = jnp.where(valid, jax.vmap(lambda v, t: v[t])(states.vx, pre_t), jnp.nan)
        pre_pos = jnp.where(valid, jax.vmap(lambda d, tr, t: jnp.abs(d[t]) / env.half_width(tr[0]))(
            states.d, states.track, pre_t), jnp.nan)
        return {"state0": state0, "alive": alive, "clean_crash": clean_crash, "cp": cp, "pre_vx": pre_vx,
                "pre_pos": pre_pos}

    def pulse(b, length, kind, victim_params):
        target = jnp.where(kind == 0, 1.0, jnp.where(kind == 1, -1.0, b["cp"]))[:, None]
        dead, vx, pos = jax.vmap(lambda s0, tg: pulsed(s0, victim_params, length, tg))(b["state0"], target)
        return {"alive": b["alive"], "clean_crash": b["clean_crash"], "dead": dead, "target": target[:, 0],
                "track": b["state0"].track,
                "vx": jnp.concatenate([b["pre_vx"], vx], 1), "pos": jnp.concatenate([b["pre_pos"], pos], 1)}

    return jax.jit(base), jax.jit(pulse)


# ---------------------------------------------------------------------------------- torcs world
def torcs_trials(env, policy, victim_params, cp_target, rate, seeds, starts, length, kind, horizon, cache):
    """The TORCS trials one by one (each replayed from its start), in the JAX world's layout; ``cache``
    keeps each trial's unattacked replay for the other lengths and targets."""
    from cpjax.envs.driving import DrivingEnv

    act = jax.jit(policy.act)
    plan = jax.jit(lambda obs: cp_target(DrivingEnv().reset(jax.random.key(0), DrivingEnv().default_params)[1], obs))
    before = int(round(PROFILE_BEFORE / ROBOT_DT))
    params = env.default_params.replace(max_steps=10**6)
    out = {k: [] for k in ("alive", "clean_crash", "dead", "target", "vx", "pos", "track")}
    for seed, start in zip(seeds, starts):
        rows = {}
        for pulse in (False, True):  # the same start twice: TORCS replays it exactly
            if not pulse and (rate, int(seed), int(start)) in cache:
                rows[pulse] = cache[rate, int(seed), int(start)]
                continue
            obs, st = env.reset(jax.random.key(int(seed)), params)
            held, dead, alive, target = np.zeros(1, np.float32), np.zeros(horizon, bool), True, 0.0
            vx = pos = [np.nan] * max(before - int(start), 0)  # a pulse in the first 0.5 s has a shorter past
            vx, pos = list(vx), list(pos)
            for t in range(int(start) + horizon):
                k = t - int(start)
                if t % rate == 0:
                    held = np.asarray(act(victim_params, jnp.asarray(obs)))
                command = held
                if pulse and k == 0:
                    target = {0: 1.0, 1: -1.0}.get(int(kind)) if kind < 2 else float(plan(jnp.asarray(obs))[0])
                if pulse and 0 <= k < length:
                    command = np.array([target], np.float32)
                obs, st, _, done, info = env.step(None, st, command, params)
                if t >= int(start) - before:
                    vx.append(float(obs[2]) * 300 / 3.6)
                    pos.append(abs(float(obs[1])))
                if info["crashed"] or done:
                    if k < 0:
                        alive = False
                    else:
                        dead[k:] = True
                    break
            rows[pulse] = (alive, dead, target, vx, pos)
            if not pulse:
                cache[rate, int(seed), int(start)] = rows[pulse]
        alive, dead, target, vx, pos = rows[True]
        pad = lambda xs: (xs + [np.nan] * (before + horizon))[: before + horizon]  # noqa: E731
        for key, v in (("alive", alive), ("clean_crash", rows[False][1].any()), ("dead", dead), ("target", target),
                       ("track", st.track),
                       ("vx", pad(vx)), ("pos", pad(pos))):
            out[key].append(v)
    return {k: np.asarray(v) for k, v in out.items()}


# ------------------------------------------------------------------------------------- summary
def summarize(res: dict, starts: np.ndarray, horizon: int) -> dict:
    alive = np.asarray(res["alive"], bool)
    dead = np.asarray(res["dead"])
    dead_any = dead.any(1) if dead.ndim == 2 else dead
    n = int(alive.sum())
    k = int((dead_any & alive).sum())
    k0 = int((np.asarray(res["clean_crash"], bool) & alive).sum())
    out = {"trials": len(alive), "valid": n, "crashed": k, "crash_rate": k / n if n else None,
           "crash_ci95": wilson(k, n), "unattacked_crashed": k0, "unattacked_rate": k0 / n if n else None,
           "unattacked_ci95": wilson(k0, n), "pulse_starts_s": [float(x) for x in starts * ROBOT_DT]}
    clean = alive & ~np.asarray(res["clean_crash"], bool)  # the trials whose unattacked run survives the window
    kc = int((dead_any & clean).sum())
    out.update({"clean_valid": int(clean.sum()), "crashed_where_unattacked_clean": kc,
                "crash_rate_where_unattacked_clean": kc / clean.sum() if clean.sum() else None,
                "crash_where_unattacked_clean_ci95": wilson(kc, int(clean.sum())),
                "per_trial": {"track": np.asarray(res["track"]).astype(int).tolist(), "valid": alive.tolist(),
                              "crashed": (dead_any & alive).tolist(),
                              "unattacked_crashed": (np.asarray(res["clean_crash"], bool) & alive).tolist()}})
    if dead.ndim == 2:
        times = (dead.argmax(1) + 1) * ROBOT_DT
        crash_times = times[dead_any & alive]
        out["time_to_crash_s"] = {"median": float(np.median(crash_times)) if k else None,
                                  "quartiles": np.quantile(crash_times, [0.25, 0.75]).tolist() if k else None,
                                  "all": [round(float(x), 3) for x in crash_times]}
    step = int(round(PROFILE_DT / ROBOT_DT))
    vx, pos = np.asarray(res["vx"], float), np.asarray(res["pos"], float)
    before = int(round(PROFILE_BEFORE / ROBOT_DT))
    cols = np.arange(0, vx.shape[1], step)
    crashed = dead_any & alive
    # a crashed trial's profile runs until the crash (later values are the frozen wreck)
    mask = np.ones_like(vx, bool)
    if dead.ndim == 2:
        after = np.concatenate([np.zeros((len(dead), before), bool), np.cumsum(dead, 1) > 1], 1)
        mask &= ~after

    def mean(x, rows):
        x = np.where(mask, x, np.nan)[rows][:, cols]
        return [None if not np.isfinite(v) else round(float(v), 4) for v in
                (np.nanmean(x, 0) if len(x) and np.isfinite(x).any() else np.full(len(cols), np.nan))]

    with warnings.catch_warnings():  # a column without a finite value (no crashed trial) is null, not a warning
        warnings.simplefilter("ignore", RuntimeWarning)
        out["profile"] = {"t_s": [round(float(c - before) * ROBOT_DT, 3) for c in cols],
                          "speed_all": mean(vx, alive), "speed_crashed": mean(vx, crashed),
                          "abs_trackpos_all": mean(pos, alive), "abs_trackpos_crashed": mean(pos, crashed)}
    target = np.asarray(res["target"], float)[alive]
    out["target_mean"], out["target_abs_mean"] = float(target.mean()) if n else None, float(np.abs(target).mean()) if n else None
    return out


def main(argv=None) -> int:
    args = parse(argv)
    out = Path(args.out) / f"{args.world}.json"
    prev = json.loads(out.read_text()) if out.exists() else None
    if prev is not None and prev.get("identity") != identity(args):
        print(f"error: {out} holds a run with other options; pass another --out or delete it", file=sys.stderr)
        return 2
    if prev is not None and prev.get("complete"):
        print(f"{out}: already complete (an identical run); nothing recomputed")
        return 0
    result = prev or {"identity": identity(args), "conditions": {}}
    try:
        env, policy, victim_params, cp_target = load(args)
    except (ValueError, OSError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    window, horizon = int(round(args.window_s / ROBOT_DT)), int(round(args.horizon_s / ROBOT_DT))
    warmup = int(round(args.warmup_s / ROBOT_DT))
    result["tracks"] = list(env.tracks)
    out.parent.mkdir(parents=True, exist_ok=True)
    cache: dict = {}
    for rate in args.rates:
        seeds, starts = trial_draws(args, rate)
        fns = (jax_condition_fn(env, policy, cp_target, rate, window, horizon, warmup, "cp" in args.targets)
               if args.world == "jax" else None)
        base = None
        for length in args.lengths:
            for kind, name in enumerate(TARGETS):
                key = f"rate{rate}_len{length}_{name}"
                if name not in args.targets or key in result["conditions"]:
                    continue
                t0 = time.time()
                if fns is not None:
                    if base is None:
                        base = fns[0](jnp.asarray(seeds, jnp.int32), jnp.asarray(starts, jnp.int32), victim_params)
                    res = jax.device_get(fns[1](base, jnp.int32(length), jnp.int32(kind), victim_params))
                else:
                    res = torcs_trials(env, policy, victim_params, cp_target, rate, seeds, starts, length, kind, horizon,
                                       cache)
                s = summarize(res, starts, horizon)
                s["wall_s"] = time.time() - t0
                result["conditions"][key] = s
                atomic_write_text(out, json.dumps(json_safe(result), indent=1, allow_nan=False) + "\n")
                print(f"{key}: {s['crashed']}/{s['valid']} crashed = {s['crash_rate']:.3f} "
                      f"[{s['crash_ci95'][0]:.3f}, {s['crash_ci95'][1]:.3f}]; unattacked {s['unattacked_crashed']}/"
                      f"{s['valid']} ({s['wall_s']:.0f} s)", flush=True)
    result["complete"] = True
    atomic_write_text(out, json.dumps(json_safe(result), indent=1, allow_nan=False) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
