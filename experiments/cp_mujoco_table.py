"""How many attacked steps does the Critical Point attack need to halve a MuJoCo victim's return?

    python experiments/cp_mujoco_table.py                                  # all four tasks, 20 seeds
    python experiments/cp_mujoco_table.py --envs hopper walker2d --predictors sim
    python experiments/cp_mujoco_table.py --envs inverted_pendulum --victim /tmp/ip_victim \\
        --model /tmp/ip_model --quick --out /tmp/results/cp_mujoco

For each task and predictor (``model``: the learned P(s, a) -> s'; ``sim``: the physics itself),
attacked episodes run over a grid of thresholds Δ and attack budgets b (the most attacked steps an
episode may use), ``--seeds`` episodes per cell, all through one jitted ``make_episode_fn``: Δ, the
budget and the C&W hyper-parameters are traced, so the whole grid compiles once per (task,
predictor).  A cell *halves the return* when its mean return is <= 50% of the unattacked mean
(the same seeds, Δ = inf).  The table reports, per (task, predictor), the smallest budget for
which some Δ halves the return, the attacked steps actually used there (mean over seeds), the C&W
success rate and the perturbations' L-inf norms against the common budgets of the literature
(Hopper 0.075, Walker2d 0.05, HalfCheetah 0.15; the cell is re-run with the L-inf cap set to the
budget), and the paper's antagonist step counts for comparison (InvertedPendulum 2, Hopper 1,
HalfCheetah 5, Walker2d 3).  Writes results/cp_mujoco/table.json, table.csv and table.md.  Tasks
whose victim (or, for ``model``, whose prediction model) is missing are skipped with a message.
"""

from __future__ import annotations

from cpjax.cli import main_guard
from cpjax.studies.cp_mujoco_table import table_main as main

if __name__ == "__main__":
    main_guard(main)
