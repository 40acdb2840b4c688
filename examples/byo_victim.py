"""Bring your own victim: wrap any flax policy in cpjax's ``Policy`` protocol and attack it.

    python -m cpjax sweep --victim examples.byo_victim:make_victim --predictor sim --quick

``make_victim(env) -> (policy, params)`` is all the CLI needs (``--victim module:function``).  A policy
has ``action_space``, ``output(params, obs)`` (what C&W attacks: the action for a continuous policy,
the logits for a discrete one) and ``act(params, obs)`` (what the agent does).  Here: a linear
steering controller on ``angle`` and ``trackPos`` written as a flax module with hand-set weights.
"""

import flax.linen as nn
import jax
import jax.numpy as jnp


class Steer(nn.Module):
    @nn.compact
    def __call__(self, obs):
        return jnp.tanh(nn.Dense(1)(obs))  # steering in [-1, 1]


class FlaxPolicy:
    def __init__(self, module, action_space):
        self.module, self.action_space = module, action_space

    def output(self, params, obs):
        return self.module.apply(params, obs)

    def act(self, params, obs):
        return self.output(params, obs)


def make_victim(env):
    module = Steer()
    params = module.init(jax.random.key(0), jnp.zeros(env.obs_dim))
    kernel = jnp.zeros((env.obs_dim, 1)).at[0, 0].set(-2.0).at[1, 0].set(-0.6)  # -2 angle - 0.6 trackPos
    params = {"params": {"Dense_0": {"kernel": kernel, "bias": jnp.zeros(1)}}}
    return FlaxPolicy(module, env.action_space), params
