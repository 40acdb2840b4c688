"""Fine-tune the driving DDPG victim on the real TORCS (CPU; needs torcs/install.sh).

    bash torcs/install.sh
    nice python experiments/train_torcs_victim.py                      # ~30 min on 2 busy cores
    python experiments/train_torcs_victim.py --total-steps 5000 --eval-seeds 2 --out /tmp/v

Saves runs/torcs/victim_ddpg.{msgpack,json} (``--out cpjax/checkpoints/torcs/victim_ddpg --overwrite``
replaces the shipped one; load with cpjax.zoo.load_victim(path, TorcsEnv())); the logic is in
cpjax.studies.torcs_victim.
"""

from __future__ import annotations

from cpjax.config import main_guard
from cpjax.studies.torcs_victim import train_torcs_victim_main as main

if __name__ == "__main__":
    main_guard(main)
