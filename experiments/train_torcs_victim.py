"""Fine-tune the driving DDPG victim on the real TORCS and ship it (CPU; needs torcs/install.sh).

    bash torcs/install.sh
    nice python experiments/train_torcs_victim.py                      # ~30 min on 2 busy cores
    python experiments/train_torcs_victim.py --total-steps 5000 --eval-seeds 2 --out /tmp/v

Saves cpjax/checkpoints/torcs/victim_ddpg.{msgpack,json} (load with
cpjax.zoo.load_victim(path, TorcsEnv())); the logic is in cpjax.studies.torcs_victim.
"""

from __future__ import annotations

import json
import sys

from cpjax.cli import parse
from cpjax.studies.torcs_victim import TorcsVictimConfig, run


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(TorcsVictimConfig, argv)
    args = argv if argv is not None else sys.argv[1:]
    result = run(cfg, command=" ".join(["python experiments/train_torcs_victim.py", *args]))
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
