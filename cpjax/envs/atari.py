"""The real Atari Pong and Breakout (ale-py, ROMs bundled) behind the ``Env`` protocol.

Not jittable: ``step`` runs the Stella emulator on the host, numpy in and out (like
``cpjax.envs.torcs``).  Unlike TORCS the state *is* forkable: ``AtariState.emulator`` holds the
serialised emulator (``ALEInterface.cloneState().serialize()``, ~7.7 kB), and ``step`` restores it
before acting, so stepping any state, any number of times, gives the same result.  That is how the
Critical Point oracle scores all |A|^N sequences (``AtariSimulatorPredictor``).

Preprocessing, each choice with its source:

* frame skip 4, the action repeated, rewards summed, the observed frame the pixel-wise max of the
  last two raw frames (Mnih et al. 2015 / 2016, the DQN and A3C papers; gym's ``MaxAndSkipEnv``);
* no sticky actions (``repeat_action_probability = 0``: the ``*NoFrameskip-v4`` games the A3C era
  trained on; Machado et al. 2018's 0.25 would make a fork's future random);
* up to ``noop_max = 30`` no-op frames at reset, drawn from the reset key (Mnih et al. 2015's
  evaluation protocol), so seeds give different episodes and the emulator is deterministic;
* grayscale (ALE's luminance palette), rows 34..193 kept (exactly the field between Pong's walls,
  whose top wall ends at row 33 and bottom wall starts at row 194; Karpathy's 80×80 Pong crop is
  35..194), then 2×2 average pooling: 80×80, scaled to [0, 1] (the paper: "re-sized as 80*80 and
  pixel values ... re-scaled to [0,1]"); Breakout's paddle rows 189..192 fall inside the crop;
* 4 stacked frames, oldest first, the reset frame repeated to fill the stack (the paper: "4
  continuous images");
* the minimal action set (Pong 6, Breakout 4); rewards are the raw score changes (not clipped);
  an episode ends at game over or after ``max_steps`` agent steps (27 000 = 108 000 frames, the
  usual cap), or, with ``points = k``, after k points (Pong) / k lost lives (Breakout).  Losing a
  life does not end a whole game (``info["lives"]`` tells).

Observation: flat float32 ``[OBS_DIM = 4·80·80 + 128]``: ``obs[:PIXELS_DIM]`` the frame stack
``[4, 80, 80]`` in [0, 1] (what the victim reads, ``pixels(obs)``), ``obs[PIXELS_DIM:]`` the RAM bytes
as floats 0..255 (what T and the RAM model read; a pixel victim ignores it, so a perturbation's
gradient there is 0).  Ball and paddle positions decode from the RAM (``cpjax.envs.atari_ram``).
"""

from __future__ import annotations

from dataclasses import dataclass

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.envs.atari_ram import POSITIONS, RAM_SIZE
from cpjax.types import Array, DiscreteSpace, PRNGKey, StepResult

FRAME_SIZE = 80
STACK = 4
PIXELS_DIM = STACK * FRAME_SIZE * FRAME_SIZE
OBS_DIM = PIXELS_DIM + RAM_SIZE
CROP_TOP = 34  # rows CROP_TOP .. CROP_TOP + 159 of the 210-row screen


@dataclass(frozen=True)
class AtariGame:
    rom: str
    num_actions: int  # the minimal action set


GAMES = {"pong": AtariGame("pong", 6), "breakout": AtariGame("breakout", 4)}


@flax.struct.dataclass
class AtariParams:
    """Per-episode settings (read on the host; not traced)."""

    max_steps: int = 27_000  # agent steps per episode
    noop_max: int = 30  # reset draws U{0..noop_max} no-op frames
    points: int = 0  # end the episode once this many points are scored (Pong) / lives lost (Breakout); 0: never


@flax.struct.dataclass
class AtariState:
    """One moment of a game; every leaf a fixed-shape array, so it also travels through ``jit``."""

    emulator: np.ndarray  # [S] uint8: the serialised ALE state (S fixed per game)
    frames: np.ndarray  # [4, 80, 80] uint8: the preprocessed frame stack, oldest first
    ram: np.ndarray  # [128] uint8
    t: np.ndarray  # int32: agent steps since reset
    lives: np.ndarray  # int32
    over: np.ndarray  # bool: game over
    points: np.ndarray  # int32: points scored by either side (Pong) / lives lost (Breakout) since reset


def preprocess(gray: np.ndarray) -> np.ndarray:
    """One 210×160 grayscale screen -> ``[80, 80]`` uint8 (crop rows 34..193, 2×2 mean)."""
    field = gray[CROP_TOP : CROP_TOP + 2 * FRAME_SIZE].astype(np.float32)
    return np.rint(field.reshape(FRAME_SIZE, 2, FRAME_SIZE, 2).mean((1, 3))).astype(np.uint8)


def preprocess_batch(gray: np.ndarray) -> np.ndarray:
    """:func:`preprocess` of every screen: ``[..., 210, 160]`` grayscale -> ``[..., 80, 80]`` uint8."""
    field = gray[..., CROP_TOP : CROP_TOP + 2 * FRAME_SIZE, :].astype(np.float32)
    pooled = field.reshape(field.shape[:-2] + (FRAME_SIZE, 2, FRAME_SIZE, 2)).mean((-3, -1))
    return np.rint(pooled).astype(np.uint8)


def observation(frames: Array, ram: Array) -> Array:
    """The flat observation ``[OBS_DIM]`` float32 of a frame stack ``[4, 80, 80]`` and RAM ``[128]``.

    Works on numpy and on traced ``jnp`` arrays (the JAX side of ``AtariSimulatorPredictor``).
    """
    xp = np if isinstance(frames, np.ndarray) else jnp
    pix = frames.reshape(-1).astype(xp.float32) / 255.0
    return xp.concatenate([pix, ram.astype(xp.float32)])


def pixels(obs: Array) -> Array:
    """The victim's input: ``[..., OBS_DIM] -> [..., 4, 80, 80]`` in [0, 1]."""
    return obs[..., :PIXELS_DIM].reshape(obs.shape[:-1] + (STACK, FRAME_SIZE, FRAME_SIZE))


def ram_of(obs: Array) -> Array:
    """The RAM part of an observation: ``[..., OBS_DIM] -> [..., 128]`` (bytes as floats)."""
    return obs[..., PIXELS_DIM:]


# the box a perturbation cannot leave: pixels in [0, 1], RAM bytes 0..255 (a pixel victim ignores
# the RAM, so C&W's gradient there is 0 and it stays as it was)
OBS_LOW = np.zeros(OBS_DIM, np.float32)
OBS_HIGH = np.concatenate([np.ones(PIXELS_DIM, np.float32), np.full(RAM_SIZE, 255.0, np.float32)])


def check_args(game: str, frame_skip: int, points: int) -> None:
    """The arguments of an Atari env (the real game's or the fork's), or one ``ValueError`` line."""
    if game not in GAMES:
        raise ValueError(f"unknown Atari game {game!r}; allowed: {', '.join(GAMES)}")
    if int(frame_skip) != frame_skip or frame_skip < 2:
        raise ValueError(f"frame_skip must be an int >= 2 (the last two frames are max-pooled), got {frame_skip!r}")
    if int(points) != points or points < 0:
        raise ValueError(f"points must be an int >= 0 (0: whole games), got {points!r}")


class AtariEnv:
    """ALE Pong or Breakout; satisfies ``cpjax.types.Env`` with numpy in and out.

    Args:
      game: ``"pong"`` or ``"breakout"``.
      frame_skip: emulator frames per agent step (4).
      points: ``default_params.points``: 0 plays whole games; k ends an episode after k points
        (Pong, either side's) or k lost lives (Breakout), the attack studies' short episodes:
        ``info["crashed"]`` then says the last point went to the opponent (Pong) or a life was
        lost (Breakout), the failure an attack aims at.
    Raises:
      ValueError: for an unknown game or a bad frame_skip / points.
      ImportError: when ale-py is not installed (``pip install ale-py``).
    """

    jittable = False  # the host drivers (cpjax.attacks.host_episode) call it eagerly

    def __init__(self, game: str = "pong", frame_skip: int = 4, points: int = 0):
        check_args(game, frame_skip, points)
        self.points = int(points)
        import ale_py

        self._ale_py = ale_py
        self.name = game
        self.game = GAMES[game]
        self.frame_skip = int(frame_skip)
        self.obs_dim = OBS_DIM
        self.obs_low, self.obs_high = OBS_LOW, OBS_HIGH
        self.positions = POSITIONS[game]
        ale = ale_py.ALEInterface()
        ale.setLoggerMode(ale_py.LoggerMode.Error)
        ale.setInt("random_seed", 0)
        ale.setFloat("repeat_action_probability", 0.0)
        ale.loadROM(ale_py.roms.get_rom_path(self.game.rom))
        self.ale = ale
        self.actions = list(ale.getMinimalActionSet())
        if len(self.actions) != self.game.num_actions:
            raise RuntimeError(f"{game}: ALE's minimal action set has {len(self.actions)} actions, expected {self.game.num_actions}")
        self.action_space = DiscreteSpace(len(self.actions))
        self.action_names = [a.name for a in self.actions]
        self.emulator_size = len(ale.cloneState().serialize())
        self._gray = np.empty((2, 210, 160), np.uint8)

    @property
    def default_params(self) -> AtariParams:
        return AtariParams(points=self.points)

    # ------------------------------------------------------------------------ emulator state
    def clone(self) -> np.ndarray:
        """The emulator's state now, serialised: ``[emulator_size]`` uint8."""
        data = np.frombuffer(self.ale.cloneState().serialize(), np.uint8)
        if data.size != self.emulator_size:
            raise RuntimeError(f"{self.name}: a serialised ALE state of {data.size} bytes, expected {self.emulator_size}")
        return data.copy()

    def restore(self, state: AtariState) -> None:
        """Put the emulator at ``state`` (any state of this game, from any ``AtariEnv``)."""
        self.ale.restoreState(self._ale_py.ALEState(np.asarray(state.emulator, np.uint8).tobytes()))

    def _state(self, frames: np.ndarray, t: int, points: int = 0) -> AtariState:
        return AtariState(
            emulator=self.clone(), frames=frames, ram=self.ale.getRAM().copy(), t=np.int32(t),
            lives=np.int32(self.ale.lives()), over=np.bool_(self.ale.game_over()), points=np.int32(points),
        )

    # ------------------------------------------------------------------------------------ api
    def reset(self, key: PRNGKey, params: AtariParams) -> tuple[np.ndarray, AtariState]:
        """A new game after ``U{0..noop_max}`` no-op frames drawn from ``key``."""
        self.ale.reset_game()
        noops = int(jax.random.randint(key, (), 0, params.noop_max + 1))
        for _ in range(noops):
            self.ale.act(self.actions[0])
        self.ale.getScreenGrayscale(self._gray[0])
        frames = np.repeat(preprocess(self._gray[0])[None], STACK, 0)
        state = self._state(frames, 0)
        return self.observe(state, params), state

    def step(self, key: PRNGKey, state: AtariState, action, params: AtariParams) -> StepResult:
        """``frame_skip`` frames of ``action`` (an index into the minimal action set) from ``state``.

        ``key`` is unused: with no sticky actions the game is deterministic given its state.
        """
        del key
        index = int(np.asarray(action))
        if not 0 <= index < self.action_space.n:
            raise ValueError(f"action {index} out of range for {self.name} ({self.action_space.n} actions)")
        self.restore(state)
        a, reward = self.actions[index], 0.0
        self._gray[0] = self._gray[1] = 0
        for i in range(self.frame_skip):
            reward += self.ale.act(a)
            if i >= self.frame_skip - 2:
                self.ale.getScreenGrayscale(self._gray[i - self.frame_skip + 2])
            if self.ale.game_over():
                if i < self.frame_skip - 1:  # ended early: the last frame seen is the one to keep
                    self.ale.getScreenGrayscale(self._gray[1])
                break
        frame = preprocess(np.maximum(self._gray[0], self._gray[1]))
        frames = np.concatenate([np.asarray(state.frames)[1:], frame[None]], 0)
        life_lost = int(self.ale.lives()) < int(state.lives)
        scored = (reward != 0.0) if self.name == "pong" else life_lost
        new = self._state(frames, int(state.t) + 1, int(state.points) + int(scored))
        ended = bool(new.over) or (params.points > 0 and int(new.points) >= params.points)
        truncated = bool(new.t >= params.max_steps) and not ended
        done = ended or truncated
        failed = (reward < 0.0) if self.name == "pong" else life_lost
        info = {"lives": int(new.lives), "truncated": truncated, "life_lost": life_lost,
                "crashed": bool(ended and failed)}
        return StepResult(self.observe(new, params), new, np.float32(reward), done, info)

    def observe(self, state: AtariState, params: AtariParams) -> np.ndarray:
        """``[OBS_DIM]`` float32: the frame stack in [0, 1], then the RAM bytes."""
        del params
        return observation(np.asarray(state.frames), np.asarray(state.ram))

    def screen(self, state: AtariState) -> np.ndarray:
        """The raw RGB screen ``[210, 160, 3]`` uint8 at ``state`` (for checks and figures)."""
        self.restore(state)
        return self.ale.getScreenRGB()


@dataclass(frozen=True)
class AtariSimulatorPredictor:
    """The real game as the Critical Point predictor: ``z`` is the ``AtariState`` itself.

    ``step`` leaves JAX through ``jax.pure_callback``: the host restores each state, plays the
    action and serialises the result, so ``CriticalPoint`` (jitted, candidates vmapped in chunks)
    scores every sequence on the emulator unchanged: the oracle, forking by restore.  ``observe``
    is plain JAX (``observation``).  ``params`` are the env's ``AtariParams``.  A frozen
    dataclass of the env, which holds an emulator and so compares by identity: two predictors
    are equal only on the same ``AtariEnv``.
    """

    env: AtariEnv

    @property
    def action_space(self) -> DiscreteSpace:
        return self.env.action_space

    def init(self, params, env_state: AtariState, obs: Array) -> AtariState:
        del params, obs
        return env_state

    def _host_step(self, z: AtariState, action: np.ndarray) -> AtariState:
        """Any leading batch shape ``[...]`` on every leaf (``vmap_method="broadcast_all"``)."""
        lead = np.shape(action)
        flat = jax.tree.map(lambda x: np.reshape(x, (-1,) + x.shape[len(lead):]), z)
        acts = np.reshape(action, (-1,))
        params = self.env.default_params
        outs = []
        for i in range(acts.shape[0]):
            zi = jax.tree.map(lambda x: x[i], flat)
            outs.append(self.env.step(None, zi, acts[i], params).state)
        stacked = jax.tree.map(lambda *xs: np.stack(xs), *outs)
        return jax.tree.map(lambda x, ref: np.reshape(x, lead + x.shape[1:]).astype(ref.dtype), stacked, z)

    def step(self, params, z: AtariState, action: Array) -> AtariState:
        del params
        shapes = jax.tree.map(lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x)), z)
        return jax.pure_callback(self._host_step, shapes, z, jnp.asarray(action, jnp.int32), vmap_method="broadcast_all")

    def observe(self, params, z: AtariState) -> Array:
        del params
        return observation(jnp.asarray(z.frames), jnp.asarray(z.ram))


class AtariVectorEnv:
    """``num_envs`` copies of the same game stepped together by ale-py's native vector env (C++
    threads): the training path for the pixel victims, giving exactly :class:`AtariEnv`'s frames.

    ale-py's env does the frame skip, the max of the last two frames, the no-op starts and the
    grayscale screen (full 210 × 160, so nothing is resized); the crop, the 2 × 2 pooling and the
    4-frame stack are :class:`AtariEnv`'s, done here (ale-py's own stack starts with blank frames;
    ours repeats the first frame, as ``AtariEnv.reset`` does).  Episodes end at game over or after
    ``max_steps`` agent steps and restart in the same step (``terminated | truncated`` then marks
    the first frame of the next episode).  No sticky actions, no fire reset, rewards unclipped.

    Args:
      game: ``"pong"`` or ``"breakout"``.
      num_envs: copies.
      seed: seeds the copies' no-op starts (copy ``i`` of a reset with ``seed`` is ale-py's ``seed + i``).
      num_threads: emulator threads (0: ale-py's choice).
      noop_max, max_steps: as :class:`AtariParams`.
    """

    def __init__(self, game: str, num_envs: int, *, seed: int = 0, num_threads: int = 0, noop_max: int = 30,
                 max_steps: int = 27_000):
        if game not in GAMES:
            raise ValueError(f"unknown Atari game {game!r}; allowed: {', '.join(GAMES)}")
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        from ale_py.vector_env import AtariVectorEnv as _Vector

        self.name, self.num_envs, self.seed = game, int(num_envs), int(seed)
        self._env = _Vector(GAMES[game].rom, self.num_envs, num_threads=num_threads, img_height=210, img_width=160,
                            grayscale=True, stack_num=1, frameskip=4, maxpool=True, noop_max=noop_max,
                            repeat_action_probability=0.0, reward_clipping=False, use_fire_reset=False,
                            episodic_life=False, max_num_frames_per_episode=4 * max_steps, autoreset_mode="SameStep")
        self.num_actions = int(self._env.single_action_space.n)
        if self.num_actions != GAMES[game].num_actions:
            raise RuntimeError(f"{game}: ale-py's vector env has {self.num_actions} actions, expected {GAMES[game].num_actions}")
        self.action_space = DiscreteSpace(self.num_actions)
        self.frames = np.zeros((self.num_envs, STACK, FRAME_SIZE, FRAME_SIZE), np.uint8)

    def _push(self, screens: np.ndarray, new: np.ndarray) -> np.ndarray:
        frame = preprocess_batch(screens[:, -1])
        self.frames[:, :-1] = self.frames[:, 1:]
        self.frames[:, -1] = frame
        self.frames[new] = frame[new, None]  # a first frame fills the whole stack
        return self.frames.copy()

    def reset(self) -> np.ndarray:
        """Every copy at a new game: frame stacks ``[B, 4, 80, 80]`` uint8."""
        screens, _ = self._env.reset(seed=self.seed)
        return self._push(screens, np.ones(self.num_envs, bool))

    def step(self, actions: np.ndarray):
        """One agent step of every copy.

        Returns:
          ``frames [B, 4, 80, 80]`` uint8 (a finished copy's are its next episode's first),
          ``reward [B]`` float32 (raw score change), ``terminated [B]`` (game over),
          ``truncated [B]`` (``max_steps``), ``lives [B]``.
        """
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or a.min() < 0 or a.max() >= self.num_actions:
            raise ValueError(f"actions must be {self.num_envs} ints in [0, {self.num_actions}), got {a!r}")
        screens, reward, term, trunc, info = self._env.step(a.astype(np.int64))
        term, trunc = np.asarray(term, bool), np.asarray(trunc, bool)
        return (self._push(screens, term | trunc), np.asarray(reward, np.float32), term, trunc,
                np.asarray(info["lives"], np.int32))

    def close(self) -> None:
        self._env.close()
