"""Native MuJoCo as CP's predictor: the exact simulator, forked from the MJX episode's state, on a CPU.

``SimulatorPredictor(MujocoEnv(...))`` forks the MJX state itself; on a CPU its vmapped forks are
slow to compile and to run (MJX steps hopper at ~0.7k env-steps/s on 2 cores, so the simulator
column of the Δ sweeps needs a GPU).  ``NativeMujocoPredictor`` plans with the reference engine
instead: the planning state is the MJX state's ``(qpos, qvel)`` and its observation, and a
prediction step hands the batch of forks (every candidate of every seed) to native float64 MuJoCo
through ``jax.pure_callback``, which steps the same ``mjModel`` brax builds for the same
``n_frames`` substeps (``cpjax.envs.mujoco_host.HostMujoco``'s physics, ~10k env-steps/s per core).
Everything else (the victim on the predicted observations, the divergence, the enumeration) stays
jitted and vmapped, so ``cpjax sweep --predictor native`` runs the same study as ``--predictor sim``.

What differs from the MJX fork: precision (float64 vs float32) and the solver's warm start (a fork
starts from zero ``qacc_warmstart``); over the few steps a CP rollout looks ahead the two agree to
~1e-3 (``tests/test_native_predictor.py``), as ``HostMujoco`` and ``MujocoEnv`` do step by step.
Hopper, walker2d and halfcheetah only (those ``HostMujoco`` covers).
"""

from __future__ import annotations

import dataclasses

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.types import Array, PyTree

__all__ = ["NativeMujocoPredictor", "NativeState"]


@flax.struct.dataclass
class NativeState:
    """A fork's planning state: generalised positions and velocities, and its observation."""

    qpos: Array
    qvel: Array
    obs: Array


@dataclasses.dataclass(frozen=True, eq=False)
class NativeMujocoPredictor:
    """Predictor (``cpjax.types.Predictor``) stepping forks of a ``MujocoEnv`` state on native MuJoCo.

    Args:
      env: the ``MujocoEnv`` the episodes run in (hopper, walker2d or halfcheetah).
    Equal by identity (it holds native MuJoCo objects), as ``SimulatorPredictor`` of a MuJoCo env is.
    """

    env: object

    def __post_init__(self):
        from cpjax.envs.mujoco_host import HostMujoco

        host = HostMujoco(self.env.name, 1, mjx_env=self.env)
        object.__setattr__(self, "_host", host)
        object.__setattr__(self, "_run", _native_steps(host))  # one callable: traced once, compiled once

    @property
    def action_space(self):
        return self.env.action_space

    def init(self, params: PyTree, env_state: PyTree, obs: Array) -> NativeState:
        del params
        ps = env_state.brax_state.pipeline_state
        return NativeState(qpos=jnp.asarray(ps.q, jnp.float32), qvel=jnp.asarray(ps.qd, jnp.float32),
                           obs=jnp.asarray(obs, jnp.float32))

    def step(self, params: PyTree, z: NativeState, action: Array) -> NativeState:
        del params
        shapes = (jax.ShapeDtypeStruct(z.qpos.shape, jnp.float32), jax.ShapeDtypeStruct(z.qvel.shape, jnp.float32),
                  jax.ShapeDtypeStruct(z.obs.shape, jnp.float32))
        action = self.env.action_space.clip(jnp.asarray(action, jnp.float32))
        qpos, qvel, obs = jax.pure_callback(self._run, shapes, z.qpos, z.qvel, action,
                                            vmap_method="broadcast_all")
        return NativeState(qpos=qpos, qvel=qvel, obs=obs)

    def observe(self, params: PyTree, z: NativeState) -> Array:
        del params
        return z.obs


def _native_steps(host):
    """The host function: one control step of every fork in the (broadcast) batch, observed as
    ``HostMujoco.step`` observes (and so as the MJX env does: the torso's ``xpos`` of the last substep)."""
    import mujoco

    model, d = host.model, host.data[0]

    def run(qpos, qvel, action):
        lead = qpos.shape[:-1]
        qp = np.asarray(qpos, np.float64).reshape(-1, model.nq)
        qv = np.asarray(qvel, np.float64).reshape(-1, model.nv)
        a = np.asarray(action, np.float64).reshape(-1, host.act_dim)
        out_p, out_v = np.empty_like(qp), np.empty_like(qv)
        out_o = np.empty((qp.shape[0], host.obs_dim), np.float32)
        for i in range(qp.shape[0]):
            mujoco.mj_resetData(model, d)
            d.qpos[:], d.qvel[:], d.ctrl[:] = qp[i], qv[i], a[i]
            for _ in range(host.n_frames):
                mujoco.mj_step(model, d)
            out_p[i], out_v[i], out_o[i] = d.qpos, d.qvel, host._observe(d)  # pylint: disable=protected-access
        return (out_p.reshape(lead + (model.nq,)).astype(np.float32),
                out_v.reshape(lead + (model.nv,)).astype(np.float32),
                out_o.reshape(lead + (host.obs_dim,)))

    return run
