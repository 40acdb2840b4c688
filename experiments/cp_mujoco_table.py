"""The Critical Point attack on the MuJoCo tasks under the protocol (``cpjax cp-table``): one
``cpjax sweep`` per (task, predictor), collated into one table.

    python experiments/cp_mujoco_table.py                                   # hopper, walker2d, halfcheetah
    python experiments/cp_mujoco_table.py --envs hopper --predictors model --quick
    python experiments/cp_mujoco_table.py --collect-only --out results/cp_mujoco

See ``cpjax.studies.cp_mujoco_table``.
"""

from __future__ import annotations

from cpjax.config import main_guard
from cpjax.studies.cp_mujoco_table import table_main as main

if __name__ == "__main__":
    main_guard(main)
