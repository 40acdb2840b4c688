"""The Critical Point attack against the when-to-attack baselines, on one victim, under the protocol.

    python experiments/compare_baselines.py                              # driving DDPG victim
    python experiments/compare_baselines.py --env driving-discrete       # adds strategically-timed
    python experiments/compare_baselines.py --env hopper --budget 3

Each method's knob is chosen on tuning seeds and reported on test seeds beside its matched
random-timing control.  Writes runs/baselines/<env>/results.json and baselines.png (``--out``
elsewhere).  See cpjax.studies.baselines.
"""

from __future__ import annotations

from cpjax.cli import main_guard, parse
from cpjax.studies.baselines import CompareBaselinesConfig, run_baselines


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(CompareBaselinesConfig, argv)
    result = run_baselines(cfg)
    for line in result["skipped"]:
        print("skipped:", line)
    for r in result["table"]:
        a, c = r["attack"], r["control"]
        ctrl = f"control {c['return_mean']:.1f} ({c['crashed']} crashed), p(crash)={r['p_crash']:.3g}" if c else "no control"
        print(f"{r['method']:>20} {r['knob']}={r['value']}: {a['return_mean']:.1f} ± {a['return_ci95']:.1f} "
              f"({a['crashed']}/{a['seeds']} crashed, {a['attacked_mean']:.2f} attacks); {ctrl}")
    print(f"written: {cfg.out}/{cfg.env}/results.json, baselines.png")
    return result


if __name__ == "__main__":
    main_guard(main)
