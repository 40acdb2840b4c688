"""MJX forks of a Gymnasium MuJoCo task: CP's candidates rolled out vmapped, on Gymnasium's own model.

The episode runs in Gymnasium (``cpjax.envs.gymnasium_env``); a fork starts from its state (qpos, qvel,
act, the solver's warm start, time: read off the snapshot on the host) and steps ``mjx.put_model`` of the
env's own ``mjModel`` for ``frame_skip`` substeps, in float32.  Observation, reward and termination are
Gymnasium's, written in JAX from the env's own settings (``_forward_reward_weight``, ``_healthy_z_range``,
...), for the tasks below in v4 and v5 (v5 pays the healthy reward only while healthy).  How close the
fork stays to Gymnasium: ``tests/test_gymnasium_env.py`` (a few steps, float32 against float64) and
``experiments/gymnasium_mjx_fidelity.py``.
"""

from __future__ import annotations

import dataclasses

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.types import Array

__all__ = ["MJX_TASKS", "GymnasiumMjxPredictor", "MjxFork", "check_mjx"]

MJX_TASKS = ("Hopper", "Walker2d", "HalfCheetah", "InvertedPendulum")


def check_mjx(name: str) -> None:
    """Refuse, in one line, ``--predictor mjx`` for a world without MJX forks (before any work)."""
    task, _, version = name.removeprefix("gymnasium:").rpartition("-")
    if not name.startswith("gymnasium:") or task not in MJX_TASKS or version not in ("v4", "v5"):
        raise ValueError(f"--predictor mjx: MJX forks exist for gymnasium:{{{','.join(MJX_TASKS)}}}-v4/v5, "
                         f"not {name!r}")


@flax.struct.dataclass
class MjxFork:
    """A fork's planning state: MJX's data, its observation, the return since reset (``return_drop`` reads
    it) and whether the fork's episode has ended."""

    data: object
    obs: Array
    ret: Array
    ended: Array


@dataclasses.dataclass(frozen=True, eq=False)
class GymnasiumMjxPredictor:
    """Predictor (``cpjax.types.Predictor``) on MJX for a ``gymnasium:<task>-v4/v5`` world (``TrackReturn``-wrapped).

    Raises:
      ValueError: a world that is not one of ``MJX_TASKS`` in v4 or v5.
    """

    env: object

    def __post_init__(self):
        from mujoco import mjx

        check_mjx(self.env.name)
        task, _, version = self.env.name.removeprefix("gymnasium:").rpartition("-")
        u = self.env.gym_env.unwrapped  # Gymnasium's env (the world's own attribute)
        for k, v in (("task", task), ("v5", version == "v5"), ("model", mjx.put_model(u.model)),
                     ("frames", int(u.frame_skip)), ("dt", float(u.dt)), ("u", u)):
            object.__setattr__(self, k, v)

    @property
    def action_space(self):
        return self.env.action_space

    def _read(self, snapshot: np.ndarray):
        """Host: qpos, qvel, act, warm start and time of each snapshot, float32."""
        snapshot = np.asarray(snapshot)
        lead = snapshot.shape[:-1]
        out = {k: [] for k in ("qpos", "qvel", "act", "qacc_warmstart", "time")}
        for snap in snapshot.reshape((-1, snapshot.shape[-1])):
            self.env.restore(snap)
            for k in out:
                out[k].append(np.asarray(getattr(self.u.data, k), np.float32))
        return tuple(np.stack(v).reshape(lead + np.shape(v[0])) for v in out.values())

    def init(self, params, env_state, obs: Array) -> MjxFork:
        """The MJX fork of a ``TrackReturnState`` of the Gymnasium world."""
        del params
        from mujoco import mjx

        d = mjx.make_data(self.model)
        shapes = tuple(jax.ShapeDtypeStruct(jnp.shape(getattr(d, k)), jnp.float32)
                       for k in ("qpos", "qvel", "act", "qacc_warmstart", "time"))
        qpos, qvel, act, warm, time = jax.pure_callback(self._read, shapes, env_state.env_state.snapshot,
                                                        vmap_method="broadcast_all")
        d = d.replace(qpos=qpos, qvel=qvel, act=act, qacc_warmstart=warm, time=time)
        return MjxFork(data=d, obs=jnp.asarray(obs, jnp.float32), ret=env_state.ret, ended=env_state.ended)

    # ------------------------------------------------------------------------ Gymnasium's task, in JAX
    def _obs(self, d) -> Array:
        u = self.u
        if self.task == "InvertedPendulum":
            return jnp.concatenate([d.qpos, d.qvel])
        qpos = d.qpos[1:] if u._exclude_current_positions_from_observation else d.qpos  # noqa: SLF001
        qvel = d.qvel if self.task == "HalfCheetah" else jnp.clip(d.qvel, -10.0, 10.0)
        return jnp.concatenate([qpos, qvel])

    def _healthy(self, d) -> Array:
        u = self.u
        z, angle = d.qpos[1], d.qpos[2]
        (zlo, zhi), (alo, ahi) = u._healthy_z_range, u._healthy_angle_range  # noqa: SLF001
        ok = (zlo < z) & (z < zhi) & (alo < angle) & (angle < ahi)
        if self.task == "Hopper":
            slo, shi = u._healthy_state_range  # noqa: SLF001
            state = jnp.concatenate([d.qpos, d.qvel])[2:]
            ok = ok & jnp.all((slo < state) & (state < shi))
        return ok

    def _reward_done(self, before, d, obs, action) -> tuple[Array, Array]:
        u = self.u
        if self.task == "InvertedPendulum":
            term = ~jnp.all(jnp.isfinite(obs)) | (jnp.abs(obs[1]) > 0.2)
            return (jnp.where(term, 0.0, 1.0) if self.v5 else jnp.float32(1.0)), term
        forward = u._forward_reward_weight * (d.qpos[0] - before.qpos[0]) / self.dt  # noqa: SLF001
        cost = u._ctrl_cost_weight * jnp.sum(jnp.square(action))  # noqa: SLF001
        if self.task == "HalfCheetah":
            return forward - cost, jnp.bool_(False)
        healthy, stop = self._healthy(d), u._terminate_when_unhealthy  # noqa: SLF001
        paid = healthy if self.v5 else (healthy | stop)
        return forward + jnp.where(paid, u._healthy_reward, 0.0) - cost, (~healthy if stop else jnp.bool_(False))  # noqa: SLF001

    def step(self, params, z: MjxFork, action: Array) -> MjxFork:
        del params
        from mujoco import mjx

        a = self.env.action_space.clip(jnp.asarray(action, jnp.float32))
        d = jax.lax.fori_loop(0, self.frames, lambda i, d: mjx.step(self.model, d), z.data.replace(ctrl=a))
        obs = self._obs(d)
        reward, term = self._reward_done(z.data, d, obs, a)
        ret = z.ret + jnp.where(z.ended, 0.0, reward)
        return MjxFork(data=d, obs=obs, ret=ret, ended=z.ended | term)

    def observe(self, params, z: MjxFork) -> Array:
        del params
        return z.obs
