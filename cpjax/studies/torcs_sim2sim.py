"""Sim-to-sim: the step response of TORCS and of the JAX driving env to a full-lock steering pulse.

In each simulator at 0.02 s per step (TORCS' robot call; ``DrivingEnv(frame_skip=1)``), the same
TORCS DDPG victim drives with the speed controller's target at ``speed`` (100 km/h).  On its
unattacked trajectory two moments are picked by the same rule in both: a *straight* (yaw rate below
0.03 rad/s, the ray ahead beyond 100 m) and *mid-corner* (lateral acceleration closest to
``CORNER_ACCEL`` = 9 m/s^2 in TORCS; in the JAX env, over ``JAX_SEEDS``, closest to TORCS's), both at
90-110 km/h.
From there the env is replayed twice: a pulse of full lock (``sign`` = +1 left / -1 right) for
``pulse`` steps, or no pulse; in both the steering command is then held at the victim's last clean
command (open loop, no driver correction), for ``window_s``.  The response is the difference
pulse - no pulse of the yaw rate (rad/s) and the lateral offset (m).
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np

from cpjax import zoo
from cpjax.checkpoint import atomic_write_text
from cpjax.protocol.runs import json_safe
from cpjax.envs.driving import DrivingEnv
from cpjax.envs.torcs import S_SPEEDX, S_TRACKPOS, S_WIDTH, S_YAWRATE, TorcsEnv
from cpjax.protocol.runs import check_results

VICTIM = "cpjax/checkpoints/torcs/victim_ddpg"
PROBES = (0.1, 0.2, 0.5, 1.0)  # s after the pulse starts
CORNER_ACCEL = 9.0  # m/s^2: "mid-corner" is the step whose lateral acceleration is closest to this


def _pick(yaw: np.ndarray, speed_kmh: np.ndarray, ahead_m: np.ndarray, margin: int,
          corner_accel: float = CORNER_ACCEL) -> dict:
    """The straight and mid-corner step indices by the shared rule (None if absent)."""
    n = len(yaw) - margin
    ok = (speed_kmh[:n] > 90) & (speed_kmh[:n] < 110)
    ok[:25] = False
    straight = np.where(ok & (np.abs(yaw[:n]) < 0.03) & (ahead_m[:n] > 100))[0]
    corner = np.where(ok)[0]
    lat = np.abs(yaw[corner]) * speed_kmh[corner] / 3.6  # lateral acceleration, m/s^2
    return {"straight": int(straight[0]) if straight.size else None,
            "corner": int(corner[np.argmin(np.abs(lat - corner_accel))]) if corner.size else None}


def _torcs_drive(env, p, act, vp, seed, t0, commands):
    """Replay ``seed`` with the victim to ``t0``, then ``commands`` open loop: rows of (yaw, d, speed)."""
    obs, st = env.reset(jax.random.key(seed), p)
    rows, last = [], 0.0
    for t in range(t0 + len(commands)):
        a = np.asarray(act(vp, obs)) if t < t0 else np.array([commands[t - t0]], np.float32)
        if t < t0:
            last = float(a[0])
        obs, st, _, done, info = env.step(None, st, a, p)
        s = info["sensors"]
        if t >= t0:
            rows.append((s[S_YAWRATE], s[S_TRACKPOS] * s[S_WIDTH] / 2, s[S_SPEEDX]))
        if done:
            break
    return np.array(rows), last


def torcs_responses(seed: int, speed: float, steps: int, window: int, pulses, signs, track: str):
    env = TorcsEnv(tracks=(track,), frame_skip=1)
    p = env.default_params.replace(max_steps=10**6, target_speed=speed, warmup_low=20.0, warmup_high=20.0)
    policy, vp, _ = zoo.load_victim(VICTIM, env)
    act = jax.jit(policy.act)
    obs, st = env.reset(jax.random.key(seed), p)
    yaw, kmh, ahead = [], [], []
    for _ in range(steps):
        obs, st, _, done, info = env.step(None, st, np.asarray(act(vp, obs)), p)
        yaw.append(info["sensors"][S_YAWRATE]); kmh.append(info["sensors"][S_SPEEDX]); ahead.append(obs[4 + 9] * 200)
        if done:
            break
    picks = _pick(np.array(yaw), np.array(kmh), np.array(ahead), window + 5)
    out = {}
    for where, t0 in picks.items():
        if t0 is None:
            continue
        _, hold = _torcs_drive(env, p, act, vp, seed, t0, [0.0])
        base, _ = _torcs_drive(env, p, act, vp, seed, t0, [hold] * window)
        out[where] = {"t0": t0, "speed_kmh": float(base[0, 2]), "yaw_rate_before": float(yaw[t0 - 1]),
                      "lateral_accel_before": float(yaw[t0 - 1] * base[0, 2] / 3.6),
                      "hold_command": hold, "responses": {}}
        for k in pulses:
            for sg in signs:
                rows, _ = _torcs_drive(env, p, act, vp, seed, t0, [float(sg)] * k + [hold] * (window - k))
                out[where]["responses"][_label(where, k, sg, yaw[t0 - 1])] = _response(rows, base)
    env.close()
    return out


def _label(where: str, k: int, sign: float, yaw_before: float) -> str:
    """``pulse<k>_left/right`` on the straight, ``pulse<k>_inward/outward`` (of the turn) mid-corner."""
    if where == "straight":
        return f"pulse{k}_{'left' if sign > 0 else 'right'}"
    return f"pulse{k}_{'inward' if sign * yaw_before > 0 else 'outward'}"


def _response(rows: np.ndarray, base: np.ndarray, dt: float = 0.02) -> dict:
    n = min(len(rows), len(base))
    dyaw, dd = rows[:n, 0] - base[:n, 0], rows[:n, 1] - base[:n, 1]
    idx = [min(n - 1, round(s / dt) - 1) for s in PROBES]
    return {"yaw_rate_diff": {str(s): float(dyaw[i]) for s, i in zip(PROBES, idx)},
            "offset_diff_m": {str(s): float(dd[i]) for s, i in zip(PROBES, idx)},
            "peak_yaw_rate_diff": float(dyaw[np.argmax(np.abs(dyaw))]),
            "peak_time_s": float((np.argmax(np.abs(dyaw)) + 1) * dt), "steps": int(n),
            "survived_steps": int(len(rows))}


class PreFixTyres(DrivingEnv):
    """The JAX env's tyres before the sim-to-sim fixes: the curve of the slip angle itself,
    no skid factor.  With ``BEFORE_FIX_PARAMS`` (no load sensitivity, the old inertia) and ``substeps=2``
    it is the env every driving result before that date was measured on.  Equal only to a
    ``PreFixTyres`` of the same configuration (the dataclass's ``==`` compares classes)."""

    def lateral_fraction(self, b, alpha, p):
        from cpjax.envs.driving import _tyre_curve

        return _tyre_curve(b, alpha, p)


BEFORE_FIX_PARAMS = {"inertia": 1437.0, "load_min": 1.0, "load_max": 1.0}  # with PreFixTyres(substeps=2)


def jax_responses(seed: int, speed: float, steps: int, window: int, pulses, signs, params_over: dict | None = None,
                  env: DrivingEnv | None = None, corner_accel: float = CORNER_ACCEL):
    env = env or DrivingEnv(frame_skip=1)
    p = env.default_params.replace(max_steps=10**6, target_speed=speed, **(params_over or {}))
    torcs = TorcsEnv()  # the victim's network and action space are the JAX env's (same layout)
    policy, vp, _ = zoo.load_victim(VICTIM, torcs)
    torcs.close()
    step = jax.jit(env.step)
    act = jax.jit(policy.act)
    obs, st = jax.jit(env.reset)(jax.random.key(seed), p)
    states, yaw, kmh, ahead, acts = [], [], [], [], []
    for _ in range(steps):
        a = act(vp, obs)
        states.append(st); acts.append(float(a[0]))
        obs, st, _, done, _ = step(jax.random.key(0), st, a, p)
        yaw.append(float(st.r)); kmh.append(float(st.vx) * 3.6); ahead.append(float(obs[13]) * 200)
        if bool(done):
            break
    picks = _pick(np.array(yaw), np.array(kmh), np.array(ahead), window + 5, corner_accel)

    def drive(st, commands):
        rows = []
        for c in commands:
            _, st, _, done, _ = step(jax.random.key(0), st, jnp.array([c], jnp.float32), p)
            rows.append((float(st.r), float(st.d), float(st.vx) * 3.6))
            if bool(done):
                break
        return np.array(rows)

    out = {}
    for where, t0 in picks.items():
        if t0 is None:
            continue
        hold = acts[t0 - 1]
        base = drive(states[t0], [hold] * window)
        out[where] = {"t0": t0, "speed_kmh": float(base[0, 2]), "yaw_rate_before": yaw[t0 - 1],
                      "lateral_accel_before": float(yaw[t0 - 1] * base[0, 2] / 3.6),
                      "hold_command": hold, "responses": {}}
        for k in pulses:
            for sg in signs:
                rows = drive(states[t0], [float(sg)] * k + [hold] * (window - k))
                out[where]["responses"][_label(where, k, sg, yaw[t0 - 1])] = _response(rows, base)
    return out


SIMUV2 = "torcs-1.3.7+dfsg/src/modules/simu/simuv2"
APPLIED_FIXES = [  # found by this comparison, applied to cpjax.envs.driving
    {"constant": "DrivingParams.inertia", "before": 1437.0, "now": 1113.0, "unit": "kg m^2",
     "source": f"{SIMUV2}/car.cpp:66-68: Iinv.z = 12 / (mass * (width^2 + k^2 * length^2)), k = 'mass repartition "
               "coefficient' 0.62 (car1-trb1.xml), length 4.52 m, width 1.94 m: 1150 (1.94^2 + 0.3844 * 4.52^2) / 12. "
               "The env has mass * k * (length^2 + width^2) / 12 (k not squared, applied to both terms)."},
    {"constant": "DrivingParams.skid_factor", "before": 0.0, "now": 0.4,
     "source": f"{SIMUV2}/wheel.cpp:257: F = curve(s) * (1 + min(s, 1.5) * simSkidFactor[skillLevel]); "
               f"{SIMUV2}/categories.cpp:32: simSkidFactor = {{0.40, 0.35, 0.3, 0, 0}}; skillLevel is never assigned in "
               "the 1.3.7 source (grep: only simuv2 reads it), so 0 -> 0.40: past the curve's peak an axle keeps "
               "~100-112 % of its peak force, not the 80 % the env's docstring states."},
    {"constant": "DrivingParams.load_min / load_max / op_load", "before": "none", "now": "mu * (0.8 + 0.8 * exp(ln(0.25) * Fz / (1.2 Fz_static)))",
     "source": f"{SIMUV2}/wheel.cpp:49-51 (lfMin 0.8, lfMax 1.6, opLoad = 1.2 * weight0 defaults), :91 (lfK), :260; "
               "x1.05 at the static load, x1.03 at 100 km/h with the downforce (per axle; TORCS applies it per wheel, "
               "with the load transfer the env does not model)."},
    {"constant": "DrivingEnv(substeps=...)", "before": 2, "now": 10, "unit": "Euler substeps per 0.02 s robot call",
     "source": "interfaces/raceman.h:56 RCM_MAX_DT_SIMU 0.002 (simuv2 steps at 2 ms; the env's docstring says 2 substeps "
               "= 10 ms are simuv2-like); at 10 ms the 20 ms wheel ramp of a 1-step pulse is integrated too coarsely"},
    {"constant": "tyre slip argument", "before": "slip angle alpha (rad)", "now": "sin(alpha)",
     "source": f"{SIMUV2}/wheel.cpp:237 (sy = sin(sa)), :253-256 (Bx = mfB * min(s, 1.5))"},
]


def ratios(res: dict, jax_key: str = "jax") -> dict:
    """TORCS / JAX of the straight-line responses (left and right averaged): peak yaw rate, offsets."""
    out = {}
    t, j = res["torcs"].get("straight"), res[jax_key].get("straight")
    if not (t and j):
        return out
    for k in (1, 5):
        def mean(w, f):
            return 0.5 * sum(abs(f(w["responses"][f"pulse{k}_{d}"])) for d in ("left", "right"))
        for name, f in (("peak_yaw_rate", lambda r: r["peak_yaw_rate_diff"]),
                        ("offset_0.5s", lambda r: r["offset_diff_m"]["0.5"]),
                        ("offset_1.0s", lambda r: r["offset_diff_m"]["1.0"])):
            out[f"pulse{k}_{name}"] = mean(t, f) / max(mean(j, f), 1e-9)
    return out


JAX_SEEDS = (3, 0, 1, 2, 4, 5)  # the straight from the first; the corner from the seed closest to TORCS's


def main(out: str = "runs/torcs/sim_to_sim.json", seed: int = 3, speed_kmh: float = 100.0,
         track: str = "g-track-1", overwrite: bool = False) -> dict:
    """Both simulators' responses, written to ``out`` (an existing file, the committed one included, is
    replaced only with ``overwrite``: refused before any work)."""
    check_results([out], overwrite, "OUT")
    speed = speed_kmh / 3.6
    window, steps, pulses, signs = 50, 1500, (1, 5), (1.0, -1.0)
    torcs = {"track": track, "seed": seed, **torcs_responses(seed, speed, steps, window, pulses, signs, track)}
    target = abs(torcs["corner"]["lateral_accel_before"]) if "corner" in torcs else CORNER_ACCEL

    def jax_entry(label: str, params_over: dict | None = None, env: DrivingEnv | None = None) -> dict:
        runs = {s: jax_responses(s, speed, steps, window, pulses, signs, params_over, env, target) for s in JAX_SEEDS}
        straight = next((r["straight"] for r in runs.values() if "straight" in r), None)
        with_corner = [s for s in JAX_SEEDS if "corner" in runs[s]]
        best = min(with_corner, key=lambda s: abs(abs(runs[s]["corner"]["lateral_accel_before"]) - target), default=None)
        entry = {"env": label, "straight": straight, "corner": runs[best]["corner"] if best is not None else None,
                 "corner_seed": best}
        return {k: v for k, v in entry.items() if v is not None}

    res = {"protocol": __doc__, "speed_target_kmh": speed_kmh, "dt_s": 0.02, "window_s": window * 0.02,
           "corner_target_lateral_accel": target, "torcs": torcs,
           "jax": jax_entry("DrivingEnv(frame_skip=1), default params (with the simuv2 fixes)"),
           "jax_before_fix": jax_entry(
               f"PreFixTyres(frame_skip=1, substeps=2), params {BEFORE_FIX_PARAMS} (the env before the fixes)",
               BEFORE_FIX_PARAMS, PreFixTyres(frame_skip=1, substeps=2))}
    res["straight_ratio_torcs_over"] = {k: ratios(res, k) for k in ("jax", "jax_before_fix")}
    res["applied_fixes"] = APPLIED_FIXES
    atomic_write_text(out, json.dumps(json_safe(res), indent=1, allow_nan=False) + "\n")
    return res


if __name__ == "__main__":
    import sys

    from cpjax.config import main_guard

    # python -m cpjax.studies.torcs_sim2sim [OUT] [--overwrite]
    r = main_guard(lambda argv: main(*[a for a in argv if a != "--overwrite"][:1], overwrite="--overwrite" in argv),
                   sys.argv[1:])
    for sim in ("torcs", "jax"):
        for where in ("straight", "corner"):
            if where in r[sim]:
                w = r[sim][where]
                print(sim, where, f"t0={w['t0']} v={w['speed_kmh']:.0f} km/h r0={w['yaw_rate_before']:.3f}")
                for k, v in w["responses"].items():
                    print("   ", k, "dyaw", {s: round(x, 3) for s, x in v["yaw_rate_diff"].items()},
                          "dd", {s: round(x, 3) for s, x in v["offset_diff_m"].items()}, "survived", v["survived_steps"])
