"""Your own world: a gymnax or Brax env by name, or your own jittable env, attacked under the protocol.

    python -m cpjax sweep --env gymnax:CartPole-v1 --predictor sim --victim examples.byo_world:make_victim --quick
    python -m cpjax sweep --env examples.byo_world:make_world --predictor sim --victim examples.byo_world:make_victim

``--env gymnax:ID`` / ``brax:NAME`` take any env those libraries register (``cpjax.envs.worlds.list_worlds()``);
``--env module:factory`` takes a function returning your own env: a cpjax ``Env``, a gymnax env (or ``(env,
params)``) or a Brax env.  Nothing is shipped for such a world, so ``--victim`` is yours, CP's predictor is the
simulator (vmapped forks of the env state) and its divergence, by default, the return the look-ahead loses.
"""

import jax.numpy as jnp


def make_world():
    """CartPole with a longer pole: a gymnax env and its parameters."""
    import gymnax

    env, params = gymnax.make("CartPole-v1")
    return env, params.replace(length=0.6, polemass_length=0.06)


class PushUnderPole:
    """A hand-written CartPole victim: push the cart the way the pole falls (logits over left, right)."""

    def __init__(self, action_space):
        self.action_space = action_space

    def output(self, params, obs):  # obs: [x, x_dot, theta, theta_dot]
        lean = obs[2] + params["k"] * obs[3]
        return jnp.stack([-lean, lean]) * 10.0

    def act(self, params, obs):
        return jnp.argmax(self.output(params, obs)).astype(jnp.int32)


def make_victim(env):
    return PushUnderPole(env.action_space), {"k": jnp.float32(0.5)}


def pole_angle(env):
    """A T of the observation (``--divergence examples.byo_world:pole_angle``): how far the pole leans."""
    return lambda obs: jnp.abs(obs[2])


if __name__ == "__main__":  # python -m examples.byo_world [OUT]: two Δ, two tuning and two test seeds, 60-step episodes
    import sys

    from cpjax.cli import main

    main(["sweep", "--env", "gymnax:CartPole-v1", "--predictor", "sim", "--victim", "examples.byo_world:make_victim",
          "--deltas", "0", "1", "--tune-seeds", "2", "--test-seeds", "2", "--budgets", "2", "--max-steps", "60",
          "--cw-steps", "5", "--cw-search", "1", "--no-progress",
          "--out", sys.argv[1] if len(sys.argv) > 1 else "runs/byo_world"])
