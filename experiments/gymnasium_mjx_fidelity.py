"""How faithfully MJX steps Gymnasium's own MuJoCo models: the question behind an MJX fork of a Gymnasium task.

    python experiments/gymnasium_mjx_fidelity.py [OUT.json]      # default: runs/gymnasium_mjx_fidelity.json

For each task, ``mjx.put_model`` of the env's own ``mjModel`` (Gymnasium's XML, its solver and time step),
then from 200 of Gymnasium's states along random-action episodes one MJX control step (``frame_skip``
substeps, float32) against Gymnasium's ``step`` (MuJoCo, float64): the largest |qpos| and |qvel| gaps; and
one 30-step open-loop fork from the reset state, the gap after 1, 3, 10 and 30 steps.
"""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

TASKS = ("Hopper-v4", "Walker2d-v4", "HalfCheetah-v4", "InvertedPendulum-v4")


def fidelity(task: str, states: int = 200, horizon: int = 30) -> dict:
    import gymnasium
    from mujoco import mjx

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gymnasium.make(task)
    u = env.unwrapped
    m = mjx.put_model(u.model)
    step = jax.jit(lambda d, a: jax.lax.fori_loop(0, u.frame_skip, lambda i, d: mjx.step(m, d), d.replace(ctrl=a)))
    gap = lambda d: (float(np.max(np.abs(np.asarray(d.qpos) - u.data.qpos))),  # noqa: E731
                     float(np.max(np.abs(np.asarray(d.qvel) - u.data.qvel))))
    env.reset(seed=0)
    env.action_space.seed(0)
    one = []
    for t in range(states):
        a = env.action_space.sample()
        d = step(mjx.put_data(u.model, u.data), jnp.asarray(a))
        _, _, term, trunc, _ = env.step(a)
        one.append(gap(d))
        if term or trunc:
            env.reset(seed=t + 1)
    env.reset(seed=1)
    d, fork = mjx.put_data(u.model, u.data), {}
    for k in range(horizon):
        a = env.action_space.sample()
        d = step(d, jnp.asarray(a))
        _, _, term, _, _ = env.step(a)
        if k + 1 in (1, 3, 10, 30):
            fork[str(k + 1)] = dict(zip(("qpos", "qvel"), gap(d)))
        if term:
            break
    e = np.array(one)
    return {"one_step": {"states": states, "qpos_max": float(e[:, 0].max()), "qvel_max": float(e[:, 1].max()),
                         "qpos_median": float(np.median(e[:, 0])), "qvel_median": float(np.median(e[:, 1]))},
            "open_loop_fork": fork, "frame_skip": int(u.frame_skip), "timestep": float(u.model.opt.timestep)}


if __name__ == "__main__":
    from importlib.metadata import version

    out = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/gymnasium_mjx_fidelity.json")
    res = {"versions": {p: version(p) for p in ("gymnasium", "mujoco", "mujoco-mjx", "jax")},
           "tasks": {t: fidelity(t) for t in TASKS}}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1) + "\n")
    for t, r in res["tasks"].items():
        print(f"{t}: one step qpos <= {r['one_step']['qpos_max']:.1e}, qvel <= {r['one_step']['qvel_max']:.1e}; "
              + ", ".join(f"{k} steps {v['qpos']:.1e} / {v['qvel']:.1e}" for k, v in r["open_loop_fork"].items()))
