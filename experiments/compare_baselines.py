"""The Critical Point attack against the when-to-attack baselines, on one victim, under the protocol.

    python experiments/compare_baselines.py                              # driving DDPG victim
    python experiments/compare_baselines.py --env driving-discrete       # adds strategically-timed
    python experiments/compare_baselines.py --env hopper --budgets 3

Each method's knob is chosen on tuning seeds and reported on test seeds beside its matched
random-timing control.  Writes runs/baselines/<env>/results.json and baselines.png (``--out``
elsewhere).  See cpjax.studies.baselines.
"""

from __future__ import annotations

from cpjax.config import main_guard
from cpjax.studies.baselines import baselines_main as main

if __name__ == "__main__":
    main_guard(main)
