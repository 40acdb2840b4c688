"""Sim-to-sim: the step response of TORCS and of the JAX driving env to a full-lock steering pulse.

In each simulator at 0.02 s per step (TORCS' robot call; ``DrivingEnv(frame_skip=1)``), the same
TORCS DDPG victim drives with the speed controller's target at ``speed`` (100 km/h).  On its
unattacked trajectory two moments are picked by the same rule in both: a *straight* (yaw rate below
0.03 rad/s, the ray ahead beyond 100 m) and *mid-corner* (the largest |yaw rate| at 90-110 km/h).
From there the env is replayed twice: a pulse of full lock (``sign`` = +1 left / -1 right) for
``pulse`` steps, or no pulse; in both the steering command is then held at the victim's last clean
command (open loop, no driver correction), for ``window_s``.  The response is the difference
pulse - no pulse of the yaw rate (rad/s) and the lateral offset (m).
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cpjax import zoo
from cpjax.checkpoint import atomic_write_text
from cpjax.envs.driving import DrivingEnv
from cpjax.envs.torcs import S_SPEEDX, S_TRACKPOS, S_WIDTH, S_YAWRATE, TorcsEnv

VICTIM = "cpjax/checkpoints/torcs/victim_ddpg"
PROBES = (0.1, 0.2, 0.5, 1.0)  # s after the pulse starts


def _pick(yaw: np.ndarray, speed_kmh: np.ndarray, ahead_m: np.ndarray, margin: int) -> dict:
    """The straight and mid-corner step indices by the shared rule (None if absent)."""
    n = len(yaw) - margin
    ok = (speed_kmh[:n] > 90) & (speed_kmh[:n] < 110)
    ok[:25] = False
    straight = np.where(ok & (np.abs(yaw[:n]) < 0.03) & (ahead_m[:n] > 100))[0]
    corner = np.where(ok)[0]
    return {"straight": int(straight[0]) if straight.size else None,
            "corner": int(corner[np.argmax(np.abs(yaw[corner]))]) if corner.size else None}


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


def jax_responses(seed: int, speed: float, steps: int, window: int, pulses, signs, params_over: dict | None = None):
    env = DrivingEnv(frame_skip=1)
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
    picks = _pick(np.array(yaw), np.array(kmh), np.array(ahead), window + 5)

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


def main(out: str = "results/torcs/sim_to_sim.json", seed: int = 3, speed_kmh: float = 100.0,
         track: str = "g-track-1") -> dict:
    speed = speed_kmh / 3.6
    window, steps, pulses, signs = 50, 1500, (1, 5), (1.0, -1.0)
    res = {"protocol": __doc__, "speed_target_kmh": speed_kmh, "dt_s": 0.02, "window_s": window * 0.02,
           "torcs": {"track": track, "seed": seed, **torcs_responses(seed, speed, steps, window, pulses, signs, track)},
           "jax": {"env": "DrivingEnv(frame_skip=1), default params", "seed": seed,
                   **jax_responses(seed, speed, steps, window, pulses, signs)}}
    atomic_write_text(out, json.dumps(res, indent=1) + "\n")
    return res


if __name__ == "__main__":
    import sys

    r = main(*sys.argv[1:2])
    for sim in ("torcs", "jax"):
        for where in ("straight", "corner"):
            if where in r[sim]:
                w = r[sim][where]
                print(sim, where, f"t0={w['t0']} v={w['speed_kmh']:.0f} km/h r0={w['yaw_rate_before']:.3f}")
                for k, v in w["responses"].items():
                    print("   ", k, "dyaw", {s: round(x, 3) for s, x in v["yaw_rate_diff"].items()},
                          "dd", {s: round(x, 3) for s, x in v["offset_diff_m"].items()}, "survived", v["survived_steps"])
