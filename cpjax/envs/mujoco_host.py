"""The brax/MJX locomotion tasks on native MuJoCo, batched on the host: fast training on a CPU.

MJX on a 2-core CPU steps hopper at ~0.7k env-steps/s (256 envs batched); native MuJoCo steps the
same model at ~30k/s in one Python loop.  ``HostMujoco(name, num_envs)`` is that: the same
``mjModel`` brax builds (``MujocoEnv(name).brax_env.sys.mj_model``, so the same XML, solver,
iterations and time step), the same ``n_frames`` substeps per control step, and the same
observation, reward, health termination and reset noise as brax's env, written in numpy on
float64 MuJoCo.  A policy trained here runs unchanged in :class:`cpjax.envs.mujoco.MujocoEnv`
(float32 MJX), where cpjax attacks it; ``tests/test_mujoco_host.py`` checks that the two agree step
by step from the same state.

It is a training tool, not a cpjax ``Env`` (not jittable, no traced params): evaluation and
attacks use ``MujocoEnv``.

Usage::

    env = HostMujoco("hopper", num_envs=8, seed=0)
    obs = env.reset()                                   # [B, obs_dim] float32
    obs, reward, terminated, truncated, final_obs = env.step(actions)   # actions [B, act_dim]

Finished episodes reset inside ``step`` (``obs`` is then the new episode's first observation,
``final_obs`` the last one of the finished episode, for bootstrapping at a time limit).
"""

from __future__ import annotations

import numpy as np

from cpjax.envs.mujoco import MujocoEnv, canonical_name

__all__ = ["HostMujoco", "HOST_TASKS"]

# brax's defaults (brax/envs/<task>.py, 0.14.2): health ranges and reward weights
_HEALTH = {
    "hopper": dict(z=(0.7, np.inf), angle=(-0.2, 0.2), state=(-100.0, 100.0), ctrl=1e-3),
    "walker2d": dict(z=(0.8, 2.0), angle=(-1.0, 1.0), state=None, ctrl=1e-3),
    "halfcheetah": dict(z=None, angle=None, state=None, ctrl=0.1),
}
HOST_TASKS: tuple[str, ...] = ("hopper", "walker2d", "halfcheetah")


class HostMujoco:
    """``num_envs`` native-MuJoCo copies of a brax locomotion task, stepped in a host loop.

    Args:
      name: ``hopper``, ``walker2d`` or ``halfcheetah`` (or a gym-style alias).
      num_envs: copies stepped together.
      seed: seeds the reset noise (numpy ``default_rng``).
      max_steps: episode length (truncation), as ``MujocoParams.max_steps``.
      mjx_env: an existing ``MujocoEnv`` of the task to take the model from (built if None).
    """

    def __init__(self, name: str, num_envs: int, seed: int = 0, max_steps: int = 1000,
                 mjx_env: MujocoEnv | None = None):
        import mujoco

        self.name = canonical_name(name)
        if self.name not in HOST_TASKS:
            raise ValueError(f"no host MuJoCo version of {name!r}; allowed: {', '.join(HOST_TASKS)}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self._mujoco = mujoco
        self.mjx_env = mjx_env if mjx_env is not None else MujocoEnv(self.name)
        brax_env = self.mjx_env.brax_env
        self.model = brax_env.sys.mj_model
        self.n_frames = int(brax_env._n_frames)  # pylint: disable=protected-access
        self.dt = self.n_frames * float(self.model.opt.timestep)
        assert abs(self.dt - self.mjx_env.dt) < 1e-6, (self.dt, self.mjx_env.dt)
        self.init_q = np.asarray(brax_env.sys.init_q, np.float64)
        self.num_envs, self.max_steps = num_envs, max_steps
        self.obs_dim, self.act_dim = self.mjx_env.obs_dim, self.mjx_env.action_space.act_dim
        self._spec = self.mjx_env._spec  # pylint: disable=protected-access
        self._health = _HEALTH[self.name]
        self._rng = np.random.default_rng(seed)
        from cpjax.limits import check_memory

        check_memory(f"num_envs={num_envs} native MuJoCo copies of {self.name}",
                     num_envs * (self.model.nbuffer + self.model.narena), "lower the number of copies")
        self.data = [mujoco.MjData(self.model) for _ in range(num_envs)]
        self.t = np.zeros(num_envs, np.int64)
        self._obs = np.zeros((num_envs, self.obs_dim), np.float32)

    # ------------------------------------------------------------------------------ one copy
    def _reset_one(self, i: int) -> None:
        d, s = self.data[i], self._spec.reset_noise_scale
        self._mujoco.mj_resetData(self.model, d)
        d.qpos[:] = self.init_q + self._rng.uniform(-s, s, self.model.nq)
        if self._spec.qvel_noise == "normal":
            d.qvel[:] = s * self._rng.standard_normal(self.model.nv)
        else:
            d.qvel[:] = self._rng.uniform(-s, s, self.model.nv)
        self._mujoco.mj_forward(self.model, d)
        self.t[i] = 0
        self._obs[i] = self._observe(d)

    def _observe(self, d) -> np.ndarray:
        """brax's ``_get_obs``: positions without x (hopper/walker2d: z read from the torso body's
        ``xpos``), then velocities (clipped to +-10 for hopper/walker2d)."""
        q = d.qpos.copy()
        if self.name != "halfcheetah":
            q[1] = d.xpos[1, 2]
        qd = d.qvel if self._spec.velocity_clip is None else np.clip(d.qvel, -self._spec.velocity_clip,
                                                                     self._spec.velocity_clip)
        return np.concatenate([q[1:], qd]).astype(np.float32)

    def _healthy(self, d) -> bool:
        h = self._health
        if h["z"] is None:
            return True
        z, angle = d.xpos[1, 2], d.qpos[2]
        ok = h["z"][0] < z < h["z"][1] and h["angle"][0] < angle < h["angle"][1]
        if h["state"] is not None:
            sv = np.concatenate([d.qpos[2:], d.qvel])
            ok = ok and bool(np.all((h["state"][0] < sv) & (sv < h["state"][1])))
        return bool(ok)

    def copy_state(self, i: int, src: "HostMujoco", j: int) -> None:
        """Copy ``i`` becomes an exact fork of ``src``'s copy ``j`` (same task), its step counter 0."""
        self._mujoco.mj_copyData(self.data[i], self.model, src.data[j])
        self.t[i] = 0
        self._obs[i] = src._obs[j]  # pylint: disable=protected-access

    def observe(self) -> np.ndarray:
        """The current observation of every copy, ``[B, obs_dim]`` float32 (what ``step`` last returned)."""
        return self._obs.copy()

    # ------------------------------------------------------------------------------ the batch
    def reset(self) -> np.ndarray:
        """Reset every copy; returns ``[B, obs_dim]`` float32."""
        for i in range(self.num_envs):
            self._reset_one(i)
        return self._obs.copy()

    def step(self, actions: np.ndarray):
        """One control step of every copy; finished copies reset.

        Args:
          actions: ``[B, act_dim]``, clipped to ``[-1, 1]``.
        Returns:
          ``obs [B, obs_dim]`` (after any reset), ``reward [B]``, ``terminated [B]`` (health),
          ``truncated [B]`` (reached ``max_steps`` without terminating), ``final_obs [B, obs_dim]``
          (the step's own observation, before any reset).
        """
        mj = self._mujoco
        a = np.clip(np.asarray(actions, np.float64), -1.0, 1.0)
        reward = np.zeros(self.num_envs, np.float32)
        term = np.zeros(self.num_envs, bool)
        trunc = np.zeros(self.num_envs, bool)
        final = np.zeros_like(self._obs)
        for i, d in enumerate(self.data):
            x0 = d.xpos[1, 0]
            d.ctrl[:] = a[i]
            for _ in range(self.n_frames):
                mj.mj_step(self.model, d)
            x_vel = (d.xpos[1, 0] - x0) / self.dt
            ctrl_cost = self._health["ctrl"] * float(np.sum(np.square(a[i])))
            healthy_reward = 0.0 if self.name == "halfcheetah" else 1.0
            reward[i] = x_vel + healthy_reward - ctrl_cost
            self.t[i] += 1
            final[i] = self._observe(d)
            term[i] = not self._healthy(d)
            trunc[i] = (not term[i]) and self.t[i] >= self.max_steps
            if term[i] or trunc[i]:
                self._reset_one(i)
            else:
                self._obs[i] = final[i]
        return self._obs.copy(), reward, term, trunc, final
