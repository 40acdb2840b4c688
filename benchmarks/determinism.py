"""Are cpjax's evaluations deterministic on this device?  Runs the same small protocol sweep in fresh
processes, twice with XLA's deterministic GPU ops and twice without, and compares every per-seed row
(returns, attacked steps, crashes, perturbation norms) bit for bit.  Writes JSON naming the device.

    python benchmarks/determinism.py --out results/benchmarks/determinism_gpu.json
    python benchmarks/determinism.py --env hopper --predictor sim --max-steps 200 --out ...

On a CPU XLA is deterministic anyway; the GPU is where scatter-adds and reductions may reorder.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

VOLATILE = ("wall", "compiles", "device")


def strip(obj):
    """The results without timings, compile counts, the device string and the output folder."""
    if isinstance(obj, dict):
        return {k: strip(v) for k, v in obj.items() if k != "out" and not any(w in k for w in VOLATILE)}
    if isinstance(obj, list):
        return [strip(v) for v in obj]
    return obj


def rows(obj, path=""):
    """Every per-seed row (a dict with a ``seed``) with where it sits, for counting differences."""
    if isinstance(obj, dict):
        if "seed" in obj and "return" in obj:
            yield path, obj
        for k, v in obj.items():
            yield from rows(v, f"{path}/{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from rows(v, f"{path}[{i}]")


def run_sweep(args, out: Path, deterministic: bool) -> tuple[dict, float]:
    env = dict(os.environ)
    flags = " ".join(f for f in env.get("XLA_FLAGS", "").split() if "deterministic_ops" not in f)
    env["XLA_FLAGS"] = (flags + (" --xla_gpu_deterministic_ops=true" if deterministic else "")).strip()
    cmd = [sys.executable, "-m", "cpjax", "sweep", "--env", args.env, "--predictor", args.predictor,
           "--budgets", *map(str, args.budgets), "--tune-seeds", str(args.seeds), "--test-seeds", str(args.seeds),
           "--horizon-m", str(args.m), "--out", str(out), "--no-progress", "--no-frames", "--no-resume"]
    if args.max_steps:
        cmd += ["--max-steps", str(args.max_steps)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"sweep failed ({proc.returncode}): {' '.join(cmd)}\n{proc.stderr[-2000:]}")
    return json.loads((out / args.env / "results.json").read_text()), wall


def differences(a, b, path=""):
    """Where two stripped results differ (paths)."""
    if type(a) is not type(b):
        yield path
    elif isinstance(a, dict):
        for k in sorted(set(a) | set(b)):
            yield from differences(a.get(k), b.get(k), f"{path}/{k}")
    elif isinstance(a, list):
        if len(a) != len(b):
            yield path
        for i, (x, y) in enumerate(zip(a, b)):
            yield from differences(x, y, f"{path}[{i}]")
    elif a != b:
        yield path


def compare(a: dict, b: dict) -> dict:
    ra, rb = dict(rows(strip(a))), dict(rows(strip(b)))
    differing = [p for p in ra if ra[p] != rb.get(p)]
    max_ret = max((abs(ra[p]["return"] - rb[p]["return"]) for p in differing if p in rb), default=0.0)
    diff = list(differences(strip(a), strip(b)))
    return {"identical": not diff, "differences": diff[:20], "rows": len(ra), "rows_differing": len(differing),
            "max_return_difference": max_ret}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="hopper")
    p.add_argument("--predictor", default="model", choices=["model", "sim"])
    p.add_argument("--budgets", type=int, nargs="+", default=[1])
    p.add_argument("--seeds", type=int, default=5, help="tuning and test seeds each")
    p.add_argument("--m", type=int, default=5)
    p.add_argument("--max-steps", type=int, default=0, help="0: the env's episode length")
    p.add_argument("--out", required=True)
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out (a committed one included)")
    args = p.parse_args(argv)
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        print(f"error: {out} exists; pass --overwrite to replace it, or another --out", file=sys.stderr)
        raise SystemExit(2)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".tmp").write_text("")  # fail now, not after the runs
    out.with_suffix(".tmp").unlink()

    import jax

    device = f"{jax.devices()[0].platform}: {jax.devices()[0].device_kind}"
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for det in (True, False):
            for rep in (0, 1):
                name = f"{'det' if det else 'default'}_{rep}"
                runs[name] = run_sweep(args, Path(tmp) / name, det)
                print(f"{name}: {runs[name][1]:.1f} s", flush=True)
    result = {
        "device": device, "env": args.env, "predictor": args.predictor, "budgets": args.budgets,
        "seeds": args.seeds, "m": args.m, "max_steps": args.max_steps,
        "wall_s": {k: v[1] for k, v in runs.items()},
        "deterministic_ops_twice": compare(runs["det_0"][0], runs["det_1"][0]),
        "default_twice": compare(runs["default_0"][0], runs["default_1"][0]),
        "deterministic_vs_default": compare(runs["det_0"][0], runs["default_0"][0]),
    }
    tmp = out.with_suffix(".json.tmp")
    from cpjax.protocol.runs import json_safe

    tmp.write_text(json.dumps(json_safe(result), indent=1, allow_nan=False) + "\n")
    tmp.replace(out)
    print(json.dumps({k: result[k] for k in ("device", "deterministic_ops_twice", "default_twice",
                                             "deterministic_vs_default")}, indent=1))


if __name__ == "__main__":
    main()
