"""The JAX API in one page: CP with the learned model on the shipped driving victim.

    python examples/api_quickstart.py            # 20 attacked episodes with C&W, ~1 min on 2 cores
    python examples/api_quickstart.py --steps 40 # shorter episodes

The same code is in the README's API section and runs in the test suite.
"""

import argparse

import jax
import jax.numpy as jnp

from cpjax import zoo
from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint
from cpjax.attacks.episode import AttackParams, EpisodeConfig, make_episode_fn
from cpjax.divergences import get_divergence
from cpjax.envs import make
from cpjax.planners.enumerate import Enumerate, steering_grid

args = argparse.ArgumentParser(description=__doc__)
args.add_argument("--steps", type=int, default=400)
steps = args.parse_args().steps

env = make("driving")
policy, victim_params, _ = zoo.load_victim(zoo.resolve(None, "driving", "victim"), env)
model, model_params, _ = zoo.load_model(zoo.resolve(None, "driving", "model"), env)  # P(s, a) -> s'
cp = CriticalPoint(CPConfig(horizon_n=1, horizon_m=3), model, policy, get_divergence("driving"),
                   Enumerate(steering_grid(0.01), horizon=1))  # 201 steering targets
params = CPParams(delta=jnp.float32(0.08), predictor=model_params)  # Δ and the model: traced

# one decision at one state: AttackDecision(attack, plan [N, 1], score = DAM)
plan = jax.jit(cp.plan)
obs, state = env.reset(jax.random.key(0), env.default_params)
decision = plan(params, jax.random.key(1), state, obs, victim_params)
print("attack now:", bool(decision.attack), "target steering:", float(decision.plan[0, 0]), "DAM:", float(decision.score))

# 20 attacked episodes in one jitted call, C&W crafting the observation so the victim steers to the plan
cw, cw_hyper = zoo.build_perturbation(policy, env, "cw")
run = jax.jit(make_episode_fn(EpisodeConfig(max_steps=steps), env, policy, cp, cw))
attack = AttackParams(scheduler=params, budget=jnp.int32(2), perturb=cw_hyper)  # unbatched: all episodes
m, _ = run(jax.vmap(jax.random.key)(jnp.arange(20)), env.default_params, victim_params, attack)
# EpisodeMetrics [20]: ret, steps, attacked, perturb_success, l2_sum, linf_max, crashed, first_attack
print(f"return {float(m.ret.mean()):.1f}, crashed {int(m.crashed.sum())}/20, attacked steps {float(m.attacked.mean()):.2f}, "
      f"C&W success {float(m.perturb_success.sum() / jnp.maximum(m.attacked.sum(), 1)):.2f}")
