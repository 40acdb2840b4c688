"""Sanity run: cpjax PPO on brax/MJX ``inverted_pendulum`` (CPU), written to a JSON file.

    python benchmarks/ppo_inverted_pendulum.py --total-steps 200000 --out results/benchmarks/ppo_inverted_pendulum.json

Reports the final deterministic evaluation return (max 1000), the training return, env-steps/s of
the jitted training calls (compilation excluded, and separately the first call with it) and the
wall time to the first call whose training return reached ``--target``.  A minimal brax -> cpjax
``Env`` adapter lives here on purpose (the library's real one is ``cpjax.envs.mujoco``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp

from cpjax.agents.ppo.train import PPOConfig, export_policy, make_train
from cpjax.config import main_guard, parse
from cpjax.protocol.runs import json_safe
from cpjax.envs.wrappers import TimeLimit
from cpjax.protocol.runs import check_results
from cpjax.types import BoxSpace


@dataclasses.dataclass(frozen=True, eq=False)
class BraxEnv:
    """Just enough of ``cpjax.types.Env`` over a brax ``PipelineEnv`` (state = brax ``State``)."""

    env: object
    name: str = "brax_inverted_pendulum"

    @property
    def obs_dim(self) -> int:
        return int(self.env.observation_size)

    @property
    def action_space(self) -> BoxSpace:
        return BoxSpace(act_dim=int(self.env.action_size), low=-1.0, high=1.0)

    @property
    def default_params(self):
        return None

    def reset(self, key, params):
        s = self.env.reset(key)
        return s.obs, s

    def step(self, key, state, action, params):
        s = self.env.step(state, action)
        return s.obs, s, s.reward, s.done > 0.5, {"truncated": jnp.bool_(False)}

    def observe(self, state, params):
        return state.obs


@dataclass(frozen=True)
class BenchConfig:
    """PPO on brax inverted_pendulum (MJX backend) on the CPU."""

    total_steps: int = field(default=200_000, metadata={"help": "env steps"})
    num_envs: int = field(default=128, metadata={"help": "parallel envs"})
    rollout_len: int = field(default=16, metadata={"help": "steps per env per iteration"})
    iters_per_call: int = field(default=4, metadata={"help": "iterations per jitted call"})
    lr: float = field(default=1e-3, metadata={"help": "Adam learning rate"})
    seed: int = field(default=0, metadata={"help": "seed"})
    target: float = field(default=1000.0, metadata={"help": "training return that counts as solved"})
    out: str = field(default="runs/benchmarks/ppo_inverted_pendulum.json", metadata={"help": "JSON output (the committed one: results/benchmarks/)"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing --out (a committed one included)"})


def main(argv: list[str] | None = None) -> dict:
    bc = parse(BenchConfig, argv)
    check_results([bc.out], bc.overwrite)  # before any work
    from brax import envs as brax_envs

    env = TimeLimit(BraxEnv(brax_envs.get_environment("inverted_pendulum", backend="mjx")), 1000)
    cfg = PPOConfig(
        num_envs=bc.num_envs, rollout_len=bc.rollout_len, epochs=4, minibatches=4, lr=bc.lr,
        gamma=0.97, gae_lambda=0.95, clip=0.2, clip_value=False, ent_coef=0.01, vf_coef=0.5,
        max_grad_norm=1.0, total_steps=bc.total_steps, actor_hidden=(32, 32),
        critic_hidden=(64, 64), normalize_obs=True, iters_per_call=bc.iters_per_call,
        eval_envs=16, eval_steps=1000, seed=bc.seed,
    )
    t_start = time.perf_counter()
    trainer = make_train(cfg, env)
    state = trainer.init(jax.random.key(cfg.seed))
    jax.block_until_ready(state)
    t_init = time.perf_counter() - t_start

    steps_per_call = cfg.steps_per_iter * cfg.iters_per_call
    n_calls = -(-cfg.num_iters // cfg.iters_per_call)
    history, t_solved, call_times = [], None, []
    for i in range(n_calls):
        t0 = time.perf_counter()
        state, m = trainer.update(state)
        jax.block_until_ready(state)
        dt = time.perf_counter() - t0
        call_times.append(dt)
        ret = float(m["last_return"][-1])  # mean over envs of their last finished episode
        row = {"call": i + 1, "env_steps": int(state.iteration) * cfg.steps_per_iter,
               "last_return": ret, "last_length": float(m["last_length"][-1]),
               "wall_s": time.perf_counter() - t_start, "call_s": dt}
        history.append(row)
        print(json.dumps(row), flush=True)
        if t_solved is None and ret >= bc.target:
            t_solved = row["wall_s"]

    train_wall = time.perf_counter() - t_start
    t0 = time.perf_counter()
    ev = jax.device_get(trainer.evaluate(state, jax.random.key(cfg.seed + 1)))
    t_eval = time.perf_counter() - t0
    policy, params = export_policy(trainer, state)
    steady = call_times[1:] or call_times
    result = {
        "env": "brax inverted_pendulum (mjx backend), TimeLimit 1000",
        "device": str(jax.devices()[0]),
        "cpu_count": os.cpu_count(),
        "load_avg_at_end": os.getloadavg(),
        "platform": platform.platform(),
        "config": dataclasses.asdict(cfg),
        "env_steps": int(state.iteration) * cfg.steps_per_iter,
        "init_s": t_init,
        "first_call_s_with_compile": call_times[0],
        "steps_per_s_steady": steps_per_call * len(steady) / sum(steady),
        "steps_per_s_overall": int(state.iteration) * cfg.steps_per_iter / sum(call_times),
        "train_wall_s": train_wall,
        "wall_s_to_target_train_return": t_solved,
        "final_train_last_return": history[-1]["last_return"],
        "eval": {k: float(v) for k, v in ev.items()},
        "eval_s_with_compile": t_eval,
        "exported_output_example": float(policy.output(params, state.obs[0])[0]),
        "history": history,
    }
    Path(bc.out).parent.mkdir(parents=True, exist_ok=True)
    Path(bc.out).write_text(json.dumps(json_safe(result), indent=1, allow_nan=False) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k not in ("history", "config")}, indent=1))
    return result


if __name__ == "__main__":
    main_guard(main)
