"""Frames of one CP-attacked MuJoCo episode beside the unattacked one (``cpjax frames``).

One seed, one Δ, one budget: the attacked and the unattacked episode are recorded in one jitted
call (``record_episodes``) and drawn with MuJoCo's own renderer, headless
(``cpjax.envs.mujoco_render``): ``frames.png`` (a filmstrip around the attacked steps, the forced
action beside the victim's own, the divergence of both episodes), ``frames.gif`` (the two
episodes side by side) and ``frames.json`` (what was drawn).  ``cpjax sweep --env <mujoco task>``
writes the same for its largest budget's chosen Δ.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import jax.numpy as jnp

from cpjax.config import parse
from cpjax.envs import MUJOCO
from cpjax.protocol.runs import check_horizons, check_results


@dataclass(frozen=True)
class FramesConfig:
    """Render one CP-attacked MuJoCo episode and the unattacked one of the same seed."""

    env: str = field(default="hopper", metadata={"help": f"MuJoCo task ({', '.join(MUJOCO)})"})
    victim: str = field(default="", metadata={"help": "victim checkpoint or module:factory (default: the shipped one)"})
    model: str = field(default="", metadata={"help": "prediction model checkpoint (default: shipped)"})
    predictor: Literal["model", "sim"] = field(default="model", metadata={"help": "learned model or the true simulator"})
    n: int = field(default=1, metadata={"flag": "--horizon-n", "help": "attack steps N"})
    m: int = field(default=5, metadata={"flag": "--horizon-m", "help": "look-ahead M >= N"})
    delta: float = field(default=0.2, metadata={"help": "CP threshold Δ, in the units of the task's divergence (0.2: hopper's shipped victim falls on seeds 0 and 1)"})
    budget: int = field(default=3, metadata={"flag": "--budgets", "help": "attack budget (max attacked steps)"})
    seed: int = field(default=0, metadata={"help": "episode seed (0..19 are the protocol's test seeds)"})
    max_steps: int = field(default=0, metadata={"help": "episode length (0: the env's, 1000)"})
    perturbation: Literal["cw", "force"] = field(default="cw", metadata={"help": "cw: C&W on the observation; force: impose the target"})
    cw_steps: int = field(default=60, metadata={"help": "C&W inner Adam steps"})
    cw_search: int = field(default=4, metadata={"help": "C&W binary search steps over c"})
    columns: int = field(default=8, metadata={"help": "frames in the filmstrip"})
    width: int = field(default=240, metadata={"help": "frame width in pixels (<= 640)"})
    height: int = field(default=180, metadata={"help": "frame height in pixels (<= 480)"})
    gif: bool = field(default=True, metadata={"help": "also write frames.gif (Pillow)"})
    out: str = field(default="runs/frames", metadata={"help": "output folder (a subfolder per env)"})
    overwrite: bool = field(default=False, metadata={"help": "replace the results of an earlier run in --out (committed ones included)"})

    def __post_init__(self):
        from cpjax.attacks.critical_point import validate_delta

        if self.env not in MUJOCO:
            raise ValueError(f"frames are for the MuJoCo tasks; got env {self.env!r}, allowed: {', '.join(MUJOCO)}")
        check_horizons(self.n, self.m)
        validate_delta(self.delta)
        if self.budget < 1 or self.max_steps < 0 or self.columns < 2:
            raise ValueError(f"need budget >= 1, max_steps >= 0, columns >= 2; got {self.budget}, {self.max_steps}, {self.columns}")
        if not (0 < self.width <= 640 and 0 < self.height <= 480):
            raise ValueError(f"frame size {self.width}x{self.height} must be within 640x480")
        if self.cw_steps < 1 or self.cw_search < 1:
            raise ValueError(f"cw_steps and cw_search must be >= 1, got {self.cw_steps}, {self.cw_search}")


def run_frames(cfg: FramesConfig) -> dict:
    """Record the two episodes and write the frames (the GL backend and the folder are checked first)."""
    from cpjax import zoo
    from cpjax.attacks.critical_point import CPParams
    from cpjax.envs.mujoco_render import headless_backend
    from cpjax.protocol.episode_plots import record_episodes, write_frames

    out = Path(cfg.out) / cfg.env
    check_results([out / n for n in ("frames.json", "frames.png", *(["frames.gif"] if cfg.gif else []))],
                  cfg.overwrite)
    backend = headless_backend()  # HeadlessGLUnavailable (an OSError: one line, exit 2) before any work
    setup = zoo.build_cp_attack(
        env_name=cfg.env, victim=cfg.victim or None, model=cfg.model or None, predictor=cfg.predictor,
        n=cfg.n, m=cfg.m, action_set="vertices", perturbation=cfg.perturbation, cw_steps=cfg.cw_steps,
        cw_search=cfg.cw_search)
    max_steps = cfg.max_steps or int(setup.env.default_params.max_steps)
    force = cfg.perturbation == "force"
    knob = CPParams(delta=jnp.float32(cfg.delta), predictor=setup.predictor_params)
    attacked, clean = record_episodes(setup.env, setup.env_params, setup.policy, setup.victim_params, setup.scheduler,
                                      setup.perturbation, setup.perturb_hyper, knob, (cfg.budget, 0), cfg.seed,
                                      max_steps, force)
    title = (f"{cfg.env}: CP (N={cfg.n}, M={cfg.m}, {cfg.predictor}, {cfg.perturbation}) Δ={cfg.delta}, budget {cfg.budget}, "
             f"seed {cfg.seed}: return {attacked['return']:.0f} vs {clean['return']:.0f} unattacked")
    return write_frames(out, setup, attacked, clean, title, cfg.columns, cfg.width, cfg.height, cfg.gif,
                        extra={"config": dataclasses.asdict(cfg), "gl_backend": backend})


def frames_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax frames`` command."""
    cfg = parse(FramesConfig, argv)
    info = run_frames(cfg)
    a, c = info["attacked"], info["unattacked"]
    print(f"{cfg.env} seed {cfg.seed}: attacked at steps {info['attacked_steps']}, return {a['return']:.1f} "
          f"({'fell' if a['crashed'] else 'did not fall'} after {a['steps']} steps) vs {c['return']:.1f} unattacked")
    names = ", ".join(["frames.png"] + (["frames.gif"] if cfg.gif else []) + ["frames.json"])
    print(f"written: {cfg.out}/{cfg.env}/{names}")
    return info
