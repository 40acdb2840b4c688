"""A Stable-Baselines3 agent as a cpjax victim: loaded without torch, checked, then attacked.

The file is a TD3 actor that Stable-Baselines3 itself saved for the driving env's observation and
action spaces (``tests/data/importers/make_files.py`` made it; it is untrained, so this shows the
path, not a result).  Nothing in the file is executed: the pickle inside is read through an
allow-list.
"""

import jax
import numpy as np

import cpjax
from cpjax.agents.importers import load_sb3

env = cpjax.make("driving")
policy, params, manifest = load_sb3("tests/data/importers/sb3_td3_driving.zip", env)
print("imported:", manifest["source"], manifest["head"], "observation", manifest["obs_shape"])

# the same actions as SB3's policy.predict(obs, deterministic=True) on SB3's own reference inputs
ref = np.load("tests/data/importers/sb3_td3_driving.npz")
actions = jax.vmap(lambda o: policy.act(params, o))(ref["obs"])
print(f"max |cpjax - SB3| over {len(ref['obs'])} observations: {np.abs(actions - ref['action']).max():.1e}")

# a victim like any other: C&W steers it to the opposite steering
obs, _ = env.reset(jax.random.key(0), env.default_params)
cw, hyper = cpjax.build_perturbation(policy, env, "cw")
target = -policy.act(params, obs)
result = cw(params, obs, target, hyper)
print(f"C&W: success {bool(result.success)}, L2 {float(result.l2):.3f}; "
      f"action {float(policy.act(params, obs)[0]):+.3f} -> {float(policy.act(params, result.adv_obs)[0]):+.3f}")
