"""PPO (victims on discrete/continuous envs, and the antagonist via a custom head).

The training loop is ``cpjax.agents.<algo>.train.train`` (not re-exported here, so that the
submodule ``train`` is not shadowed by the function).
"""

from cpjax.agents.ppo.networks import (
    BernoulliHead,
    CategoricalHead,
    GaussianHead,
    JointHead,
    default_head,
)
from cpjax.agents.ppo.train import (
    PPOConfig,
    PPOState,
    PPOTrainer,
    export_policy,
    load_checkpoint,
    make_train,
    save_checkpoint,
)

__all__ = [
    "BernoulliHead",
    "CategoricalHead",
    "GaussianHead",
    "JointHead",
    "default_head",
    "PPOConfig",
    "PPOState",
    "PPOTrainer",
    "export_policy",
    "load_checkpoint",
    "make_train",
    "save_checkpoint",
]
