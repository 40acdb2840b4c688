"""Attacks under the literature's ε, in one harness (issue 11): every-step random / FGSM / PGD / MAD and
the ε-bounded Critical Point attack beside its matched random-timing control.

    python experiments/eps_table.py --envs walker2d hopper          # Walker2d ε 0.05, Hopper ε 0.075
    python experiments/eps_table.py --envs hopper --eps hopper=0.05 hopper=0.075 --out runs/eps_hopper
    python experiments/eps_table.py --quick --envs inverted_pendulum --eps 0.1

ε bounds the victim's normalised observation (|δ_i| <= ε·std_i); CP's Δ is tuned per budget on the
tuning seeds, every row is reported on the test seeds.  Writes runs/eps_table/results.json,
results.csv and table.md (``--out`` elsewhere).  See cpjax.studies.eps_table.
"""

from __future__ import annotations

from cpjax.config import main_guard
from cpjax.studies.eps_table import eps_table_main as main

if __name__ == "__main__":
    main_guard(main)
