"""Where the Atari victims' training time goes on a CPU: ALE, the acting forward pass, one gradient
step (alone, and inside a ``lax.scan`` as a fused PPO update would run it), and the whole trainer.

    python benchmarks/atari_train_speed.py --seconds 60
    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" python benchmarks/atari_train_speed.py

Each figure is the best of ``--repeats`` timed rounds after a compile call (load only slows a round
down); the trainer figures are ``train_atari``'s own agent steps/s over ``--seconds`` after its first
iteration.  The network is the A3C one, randomly initialised (speed does not depend on the weights).
Writes ``--out`` (JSON, with the load average, since a shared machine's load changes every figure).
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import optax

from cpjax.agents.a2c import A2CConfig
from cpjax.agents.ppo.atari import ATARI_A2C, ATARI_PPO, A3CNet, train_atari
from cpjax.agents.ppo.train import PPOConfig
from cpjax.checkpoint import atomic_write_text
from cpjax.config import main_guard, parse
from cpjax.envs.atari import AtariVectorEnv
from cpjax.protocol.runs import check_results


@dataclass(frozen=True)
class SpeedConfig:
    """Time the Atari trainer's parts on this machine."""

    game: str = field(default="pong", metadata={"help": "pong or breakout"})
    envs: tuple[int, ...] = field(default=(8, 16), metadata={"help": "vector-env sizes for ALE and the forward pass"})
    threads: tuple[int, ...] = field(default=(1, 2), metadata={"help": "ALE thread counts"})
    batches: tuple[int, ...] = field(default=(32, 64, 80, 256), metadata={"help": "gradient-step batch sizes"})
    seconds: float = field(default=0.0, metadata={"help": "time each trainer (A2C, PPO) this long (0: skip)"})
    repeats: int = field(default=3, metadata={"help": "timed rounds per figure (the best is kept)"})
    out: str = field(default="runs/benchmarks/atari_train_speed.json", metadata={"help": "result JSON"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing --out (a committed one included)"})


def best_of(f, repeats: int, n: int) -> float:
    f()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(n):
            f()
        times.append((time.perf_counter() - t) / n)
    return min(times)


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(SpeedConfig, argv)
    check_results([cfg.out], cfg.overwrite)  # before any work
    res: dict = {"device": jax.devices()[0].device_kind, "cpus": os.cpu_count(), "load_before": os.getloadavg()[0],
                 "xla_flags": os.environ.get("XLA_FLAGS", ""), "ale": {}, "act": {}, "grad": {}, "grad_in_scan": {}}
    rng = np.random.default_rng(0)
    for b in cfg.envs:
        for th in cfg.threads:
            env = AtariVectorEnv(cfg.game, b, num_threads=th)
            env.reset()
            dt = best_of(lambda: env.step(rng.integers(0, env.num_actions, b)), cfg.repeats, 50)
            res["ale"][f"{b}x{th}"] = b / dt  # agent steps/s with b envs on th threads
            env.close()
    net = A3CNet(6)
    params = net.init(jax.random.key(0), jnp.zeros((1, 4, 80, 80)))
    tx = optax.rmsprop(7e-4)
    act = jax.jit(lambda p, f: net.apply(p, f.astype(jnp.float32) / 255.0))
    for b in cfg.envs:
        frames = rng.integers(0, 255, (b, 4, 80, 80), dtype=np.uint8)
        res["act"][b] = b / best_of(lambda: jax.block_until_ready(act(params, frames)), cfg.repeats, 20)

    def step(carry, frames):
        p, o = carry
        g = jax.grad(lambda q: sum(jnp.mean(x**2) for x in net.apply(q, frames.astype(jnp.float32) / 255.0)))(p)
        u, o = tx.update(g, o, p)
        return (optax.apply_updates(p, u), o), None

    one = jax.jit(lambda p, o, f: step((p, o), f)[0])
    scanned = jax.jit(lambda p, o, fs: jax.lax.scan(step, (p, o), fs)[0])
    opt = tx.init(params)
    for n in cfg.batches:
        fs = jnp.asarray(rng.integers(0, 255, (4, n, 4, 80, 80), dtype=np.uint8))
        res["grad"][n] = n / best_of(lambda: jax.block_until_ready(one(params, opt, fs[0])), cfg.repeats, 4)
        res["grad_in_scan"][n] = 4 * n / best_of(lambda: jax.block_until_ready(scanned(params, opt, fs)), cfg.repeats, 1)
    for name, tcfg in (("a2c", A2CConfig(**ATARI_A2C)), ("ppo", PPOConfig(**ATARI_PPO))) if cfg.seconds else ():
        t0: list = []

        def stop(state, row, t0=t0):
            t0.append(time.perf_counter())
            return t0[-1] - t0[0] > cfg.seconds

        _, hist = train_atari(tcfg, cfg.game, num_threads=max(cfg.threads), progress=False, on_call=stop)
        res[f"trainer_{name}"] = {"agent_steps_per_s": hist[-1]["steps_per_s"], "load": os.getloadavg()[0]}
    res["load_after"] = os.getloadavg()[0]
    res["units"] = "ale, trainer: agent steps/s; act: frame stacks/s; grad, grad_in_scan: samples/s"
    res["command"] = "python benchmarks/atari_train_speed.py " + " ".join(argv if argv is not None else sys.argv[1:])
    atomic_write_text(cfg.out, json.dumps(res, indent=1, allow_nan=False) + "\n")
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main_guard(main)
