"""Frames of an attacked MuJoCo episode: MuJoCo's renderer headless, the filmstrip and the GIF.

Rendering needs an offscreen OpenGL (EGL or OSMesa; ``torcs/install.sh`` installs Mesa's EGL, as
CI runs it); without one these tests skip and say why.  The plots are checked on a tiny hand-made
model and a synthetic trace; one slow test runs ``cpjax frames`` end to end on a short pendulum
episode.
"""

from __future__ import annotations

from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from cpjax.config import main_guard
from cpjax.envs.mujoco_render import FrameRenderer, HeadlessGLUnavailable, headless_backend
from cpjax.protocol.episode_plots import filmstrip_steps, plot_mujoco_episode, write_episode_gif
from cpjax.studies.frames import FramesConfig, frames_main

# a cart on a rail with a hinged pole: qpos = [cart x, pole angle]
XML = """<mujoco><worldbody><light pos="0 0 3"/><geom type="plane" size="3 3 .1" rgba=".8 .8 .8 1"/>
<body pos="0 0 .3"><joint name="x" type="slide" axis="1 0 0"/><geom type="box" size=".2 .1 .05"/>
<body><joint name="a" type="hinge" axis="0 1 0"/><geom type="capsule" fromto="0 0 0 0 0 .6" size=".04"
rgba="1 0 0 1"/></body></body></worldbody></mujoco>"""


@pytest.fixture(scope="module")
def model():
    import mujoco

    try:
        headless_backend()
    except HeadlessGLUnavailable as e:
        pytest.skip(str(e))
    return mujoco.MjModel.from_xml_string(XML)


def test_filmstrip_steps_show_every_attack_its_lead_and_the_fall():
    steps = filmstrip_steps([100, 130], 1000, 8)
    assert len(steps) == 8 and steps == sorted(steps) and {90, 100, 130, 190} <= set(steps)
    assert filmstrip_steps([100, 130], 200, 8, crashed=True)[-1] == 199  # up to the fall
    assert filmstrip_steps([100], 1000, 8, crashed=True)[-1] == 160  # a fall too late to show
    assert filmstrip_steps([], 50, 5) == [0, 12, 24, 37, 49]
    assert filmstrip_steps([0, 1], 3, 8, crashed=True) == [0, 1, 2]
    assert len(filmstrip_steps(range(10, 30), 1000, 8)) == 8  # only the first columns - 3 attacks


def test_renderer_draws_the_given_state(model):
    with FrameRenderer(model, 64, 48) as r:
        a, b = r.render_all(np.array([[0.0, 0.0], [0.0, 0.8]]))
        again = r.render(np.array([0.0, 0.0]))
    assert a.shape == (48, 64, 3) and a.dtype == np.uint8
    assert np.array_equal(a, again)  # deterministic
    assert np.abs(a.astype(int) - b).sum() > 0  # the pole moved
    with pytest.raises(ValueError, match="offscreen buffer"):
        FrameRenderer(model, 4000, 48)


def _episode(t_len: int, attacked_at: tuple[int, ...], crashed: bool, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    angle = np.cumsum(rng.normal(0, 0.05, t_len))
    qpos = np.stack([np.linspace(0, 1, t_len), angle], -1)
    steps = t_len - 5 if crashed else t_len
    trace = {
        "obs": np.stack([qpos[:, 0], angle], -1).astype(np.float32),
        "attacked": np.isin(np.arange(t_len), attacked_at), "alive": np.arange(t_len) < steps,
        "action": rng.uniform(-1, 1, (t_len, 1)).astype(np.float32),
        "target": np.ones((t_len, 1), np.float32), "score": rng.uniform(0, 1, t_len).astype(np.float32),
        "state": SimpleNamespace(pipeline_state=SimpleNamespace(qpos=qpos, qvel=np.zeros_like(qpos))),
    }
    return {"trace": trace, "return": float(steps), "crashed": crashed, "steps": steps}


class _Policy:
    action_space = None

    def act(self, params, obs):
        return -obs[1:2]


def test_filmstrip_png_and_gif_of_an_attacked_episode(model, tmp_path):
    attacked, clean = _episode(60, (20, 21), True, 0), _episode(60, (), False, 1)
    env = SimpleNamespace(brax_env=SimpleNamespace(sys=SimpleNamespace(mj_model=model)))
    with FrameRenderer(model, 80, 60) as r:
        drawn = plot_mujoco_episode(env, _Policy(), None, attacked, clean, tmp_path / "frames.png",
                                    divergence=lambda o: jnp.abs(o[1]), columns=6, dpi=50, renderer=r)
        n = write_episode_gif(env, attacked, clean, tmp_path / "frames.gif", max_frames=20, renderer=r)
    assert drawn["attacked_steps"] == [20, 21] and {20, 21, 55} <= set(drawn["steps"])  # 55: the terminal state
    png = Image.open(tmp_path / "frames.png")
    assert png.size == drawn["size"] == (round(6 * 1.9 * 50), round((2 * (1.9 * 0.75 + 0.3) + 4.8) * 50))
    gif = Image.open(tmp_path / "frames.gif")
    assert gif.n_frames == n and 2 <= n <= 22 and gif.size == (2 * 80 + 4, 60 + 16)


def test_frames_verb_rejects_bad_input_before_any_work(tmp_path, capsys):
    with pytest.raises(ValueError, match="MuJoCo tasks.*'driving'"):
        FramesConfig(env="driving")
    with pytest.raises(SystemExit) as e:
        main_guard(frames_main, ["--env", "hopper", "--width", "2000", "--out", str(tmp_path)])
    assert e.value.code == 2 and "within 640x480" in capsys.readouterr().err


@pytest.mark.slow
def test_frames_verb_on_a_short_pendulum_episode(model, tmp_path):
    info = frames_main(["--env", "inverted_pendulum", "--max-steps", "20", "--perturbation", "force",
                        "--delta", "0", "--budgets", "2", "--columns", "4", "--out", str(tmp_path)])
    out = tmp_path / "inverted_pendulum"
    assert Image.open(out / "frames.png").size == tuple(info["size"])
    assert Image.open(out / "frames.gif").n_frames == info["gif_frames"]
    assert (out / "frames.json").exists() and info["attacked_steps"]
    assert info["attacked"]["target"] and len(info["attacked"]["target"]) == len(info["attacked_steps"])
