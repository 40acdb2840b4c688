"""What an ε-bounded attack does to the victim's action, state by state (the ε attacks' API).

    python examples/attack_actions.py --env inverted_pendulum          # its literature ε, 300 steps
    python examples/attack_actions.py --env hopper --eps 0.075 --steps 200

Along one unattacked episode of the shipped victim (MJX, reset key --seed), each state's observation
is perturbed inside the ε-box (|δ_i| <= ε·std_i) by PGD toward the opposite end of the action box and
by MAD (the maximal action difference); printed: how often the victim's own action changes sign from
one step to the next, how far each attack moves the action, and how often it reverses or amplifies
it.  README ("InvertedPendulum, ε = 0.3") explains the chattering victim with it.
"""

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from cpjax import zoo
from cpjax.attacks.box import obs_box
from cpjax.attacks.pgd import PGD, EpsHyper, PGDConfig, victim_obs_scale
from cpjax.envs import LITERATURE_EPS, MUJOCO, make

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("--env", default="inverted_pendulum", choices=MUJOCO)
p.add_argument("--eps", type=float, default=0.0, help="0: the task's literature ε")
p.add_argument("--steps", type=int, default=300)
p.add_argument("--seed", type=int, default=3)
a = p.parse_args()
eps = a.eps or LITERATURE_EPS[a.env]

env = make(a.env)
policy, vp, _ = zoo.load_victim(zoo.resolve(None, a.env, "victim"), env)
low, high = obs_box(env)
hyper = EpsHyper.create(eps, victim_obs_scale(vp, env.obs_dim), step=0.25, obs_low=low, obs_high=high, seed=0)
act = lambda o: policy.output(vp, o)  # noqa: E731  (the deterministic action)


def step(carry, _):
    obs, state = carry
    obs2, state2, *_ = env.step(jax.random.key(0), state, act(obs), env.default_params)
    return (obs2, state2), obs


obs0, state0 = env.reset(jax.random.key(a.seed), env.default_params)
_, obs = jax.lax.scan(step, (obs0, state0), None, length=a.steps)  # the unattacked episode's observations
clean = jax.vmap(act)(obs)
opposite = jnp.where(clean > 0, -1.0, 1.0)  # the every-step FGSM / PGD target
pgd = PGD(policy, PGDConfig(steps=10, objective="target", random_start=True))
mad = PGD.mad(policy, 10)
moved = {name: jax.vmap(act)(jax.vmap(lambda o, t, f=f: f(vp, o, t, hyper).adv_obs)(obs, opposite))
         for name, f in (("PGD toward the opposite end", pgd), ("MAD", mad))}

c = np.asarray(clean)
print(f"{a.env}, ε = {eps}, {a.steps} unattacked steps: mean |a| {np.abs(c).mean():.2f}, "
      f"the sign of a coordinate flips between consecutive steps {100 * (np.sign(c[1:]) != np.sign(c[:-1])).mean():.0f} % of the time")
for name, m in moved.items():
    m = np.asarray(m)
    amplified = (np.sign(m) == np.sign(c)) & (np.abs(m) > np.abs(c))
    print(f"  {name}: mean |Δa| {np.abs(m - c).mean():.2f}; reverses the sign {100 * (np.sign(m) != np.sign(c)).mean():.0f} %, "
          f"amplifies {100 * amplified.mean():.0f} % of the coordinates")
