"""``cpjax sweep``: the Δ sweep of the Critical Point attack under the evaluation protocol
(``experiments/sweep_delta.py``); the engine is :mod:`cpjax.protocol.sweep`, the real TORCS's
:mod:`cpjax.protocol.torcs_sweep`.
"""

from __future__ import annotations

from pathlib import Path

from cpjax.config import parse_either
from cpjax.protocol.runs import num
from cpjax.protocol.sweep import SweepConfig, compare_with_reference, run_sweep

DESCRIPTION = (f"{SweepConfig.__doc__}\n\nWith --env torcs: the real TORCS, a host-loop study "
               "(cpjax.protocol.torcs_sweep), with the flags marked '--env torcs only' and its own defaults.")


def sweep_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax sweep`` command (``--env torcs``: the real TORCS, a host-loop study)."""
    import shlex
    import sys

    from cpjax.protocol import torcs_sweep

    cfg = parse_either(SweepConfig, torcs_sweep.TorcsCPConfig, argv, lambda given: given.get("env") == "torcs",
                       "--env torcs", description=DESCRIPTION)
    if isinstance(cfg, torcs_sweep.TorcsCPConfig):
        return torcs_sweep.run_main(cfg, "cpjax sweep " + shlex.join(argv if argv is not None else sys.argv[1:]))
    result = run_sweep(cfg)
    print(f"unattacked return (test seeds): "
          f"{sum(num(r['return']) for r in result['reference']['test']) / len(result['reference']['test']):.1f}")
    for r in result["table"]:
        a, c = ({k: num(v) if v is None else v for k, v in x.items()} for x in (r["attack"], r["control"]))
        print(f"budget {r['budget']}: Δ={r['delta']}  CP {a['return_mean']:.1f} ± {a['return_ci95']:.1f} "
              f"({a['crashed']}/{a['seeds']} crashed, {a['attacked_mean']:.2f} attacks)  "
              f"control {c['return_mean']:.1f} ± {c['return_ci95']:.1f} ({c['crashed']} crashed)  "
              f"p(crash)={num(r['p_crash']):.3g} p(return)={num(r['p_return']):.3g}")
    for line in compare_with_reference(result):
        print(line)
    out = result["config"]["out"]  # the resolved folder (--quick's own by default)
    plots = [f for f in ("episode.png", "frames.png", "frames.gif") if (Path(out) / cfg.env / f).exists()]
    print(f"in {out}/{cfg.env}/: " + ", ".join(["results.json", "results.csv", "sweep.png", *plots]))
    return result

