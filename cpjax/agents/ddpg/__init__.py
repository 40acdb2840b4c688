"""DDPG, and TD3 with ``DDPGConfig(td3=True)``.

The training loop is ``cpjax.agents.<algo>.train.train`` (not re-exported here, so that the
submodule ``train`` is not shadowed by the function).
"""

from cpjax.agents.ddpg.train import (
    DDPGConfig,
    DDPGState,
    DDPGTrainer,
    export_policy,
    load_checkpoint,
    make_train,
    save_checkpoint,
)

__all__ = [
    "DDPGConfig",
    "DDPGState",
    "DDPGTrainer",
    "export_policy",
    "load_checkpoint",
    "make_train",
    "save_checkpoint",
]
