"""cpjax eps-blocks: one block of k consecutive ε-bounded steps forked at every start of victim episodes."""
import json

import pytest

from cpjax.studies.eps_blocks import EpsBlocksConfig, run_eps_blocks
from cpjax.protocol.runs import RunMismatch
from fakes import cli_fails

pytest.importorskip("mujoco")


def _cfg(tmp_path, **kw):
    base = dict(env="hopper", episodes=1, max_steps=30, stride=10, ks=(1, 3), pgd_steps=2, out=str(tmp_path),
                progress=False)
    return EpsBlocksConfig(**{**base, **kw})


def test_a_vanishing_eps_gives_back_the_unattacked_return(tmp_path):
    """With ε ~ 0 every fork replays the unattacked episode: prefix + fork return = its return."""
    res = run_eps_blocks(_cfg(tmp_path, eps=1e-9))
    ep = res["episodes"][0]
    assert ep["starts"] == [0, 10, 20] and ep["length"] == 30
    for v in ep["k"].values():
        assert all(abs(c - ep["natural"]) < 0.2 for c in v["curve"])  # the curve is rounded to 0.1
        assert abs(v["best_return"] - ep["natural"]) < 1e-3 * abs(ep["natural"])


def test_the_literature_eps_moves_the_return_and_an_identical_run_resumes(tmp_path, monkeypatch):
    cfg = _cfg(tmp_path)
    res = run_eps_blocks(cfg)
    assert res["eps"] == 0.075 and res["complete"]
    ep = res["episodes"][0]
    assert any(abs(c - ep["natural"]) > 1e-3 for v in ep["k"].values() for c in v["curve"])
    (row1, row3) = res["summary"]
    assert (row1["k"], row3["k"]) == (1, 3) and row1["episodes"] == 1
    assert row1["upto_drop_mean"] == row1["drop_mean"]
    assert row3["upto_drop_mean"] == max(row1["drop_mean"], row3["drop_mean"])  # one episode: its best k' <= 3
    for row in (row1, row3):  # the oracle's start and aim do at least as much as a random one on average
        assert row["random_drop_mean"] <= row["drop_mean"] + 1e-9 and 0.0 <= row["random_fall_rate"] <= 1.0
    back = json.loads((tmp_path / "hopper" / "results.json").read_text())
    assert back["summary"] == res["summary"]
    assert (tmp_path / "hopper" / "blocks.png").stat().st_size > 0
    assert (tmp_path / "hopper" / "results.csv").read_text().startswith("k,episodes,drop_mean")

    import cpjax.studies.eps_blocks as eb

    monkeypatch.setattr(eb, "run_episode", lambda *a, **k: pytest.fail("a finished episode was recomputed"))
    before = (tmp_path / "hopper" / "results.json").read_bytes()
    assert run_eps_blocks(cfg)["episodes"] == res["episodes"]
    assert (tmp_path / "hopper" / "results.json").read_bytes() == before  # the first run's record, kept
    with pytest.raises(RunMismatch, match="another configuration"):
        run_eps_blocks(_cfg(tmp_path, stride=15))


@pytest.mark.parametrize("args, needle", [
    (["--env", "inverted_pendulum"], "inverted_pendulum"),
    (["--ks", "0"], "--ks must be ints >= 1"),
    (["--eps", "-0.1"], "-0.1"),
    (["--stride", "0"], "--stride must be >= 1"),
    (["--pgd-step", "0"], "--pgd-step must be > 0"),
])
def test_bad_input_is_one_line(capsys, args, needle):
    cli_fails(capsys, ["eps-blocks", *args], needle)
