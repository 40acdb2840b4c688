"""One process of D devices against D processes of one device, on the same small sweep, in one run.

    nice python benchmarks/distributed.py --out results/benchmarks/distributed_cpu.json

Runs ``cpjax sweep`` (the driving env, the shipped victim and model) twice as commands: the baseline
``--devices all`` in one process with ``XLA_FLAGS=--xla_force_host_platform_device_count=D``, then
``--processes D`` with one CPU device each (gloo collectives).  Reports each run's wall time (the
whole command: interpreters, compiles, the study) and the study's own ``wall_s_this_run`` (process
0's, from its results.json), the ratio, and whether the two results are equal (they should be, bit
for bit: the per-device batches are the same).  On one CPU host both layouts share the same cores,
so no speed-up is expected; the figure measures what the processes and their collectives cost.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from cpjax.checkpoint import atomic_write_text
from cpjax.cli import main_guard, parse
from cpjax.protocol.runs import check_results, json_safe

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class DistributedBenchConfig:
    """1 process x D devices vs D processes x 1 device on one small sweep (equal results, wall times)."""

    devices: int = field(default=2, metadata={"help": "D: devices of the one process, and processes of the other run"})
    tune_seeds: int = field(default=4, metadata={"help": "tuning seeds of the sweep"})
    test_seeds: int = field(default=4, metadata={"help": "test seeds of the sweep"})
    deltas: tuple[float, ...] = field(default=(0.02, 0.5), metadata={"help": "the Δ grid"})
    max_steps: int = field(default=100, metadata={"help": "episode length"})
    cw_steps: int = field(default=5, metadata={"help": "C&W inner steps"})
    out: str = field(default="runs/benchmarks/distributed.json", metadata={"help": "output JSON"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing --out (a committed one included)"})

    def __post_init__(self):
        if self.devices < 2:
            raise ValueError(f"--devices must be >= 2, got {self.devices}")
        for name in ("tune_seeds", "test_seeds", "max_steps", "cw_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")


def _sweep(cfg: DistributedBenchConfig, out: Path, layout: list[str], local_devices: int) -> dict:
    argv = [sys.executable, "-m", "cpjax", "sweep", "--tune-seeds", str(cfg.tune_seeds), "--test-seeds",
            str(cfg.test_seeds), "--budgets", "1", "--deltas", *map(str, cfg.deltas), "--max-steps", str(cfg.max_steps),
            "--cw-steps", str(cfg.cw_steps), "--cw-search", "1", "--action-set-size", "11", "--no-progress",
            "--no-frames", "--out", str(out), *layout]
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={local_devices}",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    t0 = time.perf_counter()
    done = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode:
        raise RuntimeError(f"{' '.join(layout)}: exit code {done.returncode}: {done.stderr.strip()[-400:]}")
    res = json.loads((out / "driving" / "results.json").read_text())
    return {"layout": " ".join(layout), "command_wall_s": wall, "study_wall_s": res["wall_s_this_run"],
            "compiles": res["compiles_this_run"], "device": res["device"], "result": res}


def run(cfg: DistributedBenchConfig) -> dict:
    d = cfg.devices
    with tempfile.TemporaryDirectory(prefix="cpjax-dist-bench-") as tmp:
        one = _sweep(cfg, Path(tmp) / "one", ["--devices", "all"], d)
        many = _sweep(cfg, Path(tmp) / "many", ["--processes", str(d)], 1)
    keys = ("identity", "seeds", "reference", "budgets", "table")
    equal = all(one["result"][k] == many["result"][k] for k in keys)
    rows = [{k: v for k, v in r.items() if k != "result"} for r in (one, many)]
    return {
        "benchmark": "distributed", "config": cfg.__dict__, "machine": {"cpus": os.cpu_count(),
                                                                       "platform": platform.platform()},
        "baseline": {**rows[0], "processes": 1, "devices_per_process": d},
        "distributed": {**rows[1], "processes": d, "devices_per_process": 1},
        "study_wall_ratio": many["study_wall_s"] / one["study_wall_s"],
        "command_wall_ratio": many["command_wall_s"] / one["command_wall_s"],
        "results_equal": equal,
        "episodes": len(one["result"]["reference"]["tune"]) + len(one["result"]["reference"]["test"])
        + sum(len(b["test"]) + len(b["control"]) + len(b["tuning"]) * cfg.tune_seeds
              for b in one["result"]["budgets"].values()),
    }


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(DistributedBenchConfig, argv)
    check_results([cfg.out], cfg.overwrite)
    res = run(cfg)
    atomic_write_text(cfg.out, json.dumps(json_safe(res), indent=1, allow_nan=False) + "\n")
    for k in ("baseline", "distributed"):
        r = res[k]
        print(f"{r['processes']} process(es) x {r['devices_per_process']} device(s): study {r['study_wall_s']:.1f} s, "
              f"command {r['command_wall_s']:.1f} s")
    print(f"ratio (distributed / baseline): study {res['study_wall_ratio']:.2f}, command {res['command_wall_ratio']:.2f}; "
          f"results equal: {res['results_equal']}; written to {cfg.out}")
    return res


if __name__ == "__main__":
    main_guard(main)
