"""The JAX API in one page: CP with the learned model on the shipped driving victim, under the protocol.

    python examples/api_quickstart.py      # ~1-2 min on 2 CPU cores

Everything below this docstring is the README's API block, character for character (tests/test_docs.py
checks it, and tests/test_examples.py runs this file).
"""
import jax
import cpjax

env = cpjax.make("driving")                                                  # the JAX driving world
policy, victim_params, _ = cpjax.load_victim(cpjax.shipped("driving", "victim"), env)
model, model_params, _ = cpjax.load_model(cpjax.shipped("driving", "model"), env)   # P(s, a) -> s'
planner = cpjax.Enumerate(cpjax.steering_grid(0.01), horizon=1)              # 201 steering targets
cp = cpjax.CriticalPoint(cpjax.CPConfig(horizon_n=1, horizon_m=3), model, policy,
                         cpjax.get_divergence("driving"), planner)
params = cpjax.CPParams.create(0.08, model_params)                           # Δ and the model: traced

# one decision at one state: attack now?, the plan [N, act_dim], its DAM
obs, state = env.reset(jax.random.key(0), env.default_params)
decision = jax.jit(cp.plan)(params, jax.random.key(1), state, obs, victim_params)
print("attack:", bool(decision.attack), "plan:", decision.plan[:, 0], "DAM:", float(decision.score))

# the protocol: Δ chosen on tuning seeds, reported on test seeds beside the matched random-timing control
cw, cw_hyper = cpjax.build_perturbation(policy, env, "cw")                   # C&W steers the victim to the plan
study = cpjax.Study(env, env.default_params, policy, victim_params, cp, cw, cw_hyper, max_steps=150)
out = study.tune_and_test(lambda d: cpjax.CPParams.create(d, model_params), [0.04, 0.12],
                          cpjax.Seeds.split(n_tune=4, n_test=4), budget=2)
a, c = out["comparison"]["attack"], out["comparison"]["control"]
print(f"Δ = {out['chosen']}: CP return {a['return_mean']:.0f}, crashed {a['crashed']}/4; "
      f"control {c['return_mean']:.0f}, crashed {c['crashed']}/4")
