"""A resume reads the content of every checkpoint a run uses, its manifest included: the real
TORCS sweep refuses a run folder whose model or victim was replaced since, before TORCS starts,
and keeps a complete identical run's record as it was."""

from __future__ import annotations

import json
import shutil

import pytest

from cpjax import zoo
from cpjax.protocol import torcs_sweep as torcs_cp
from cpjax.protocol.runs import RunMismatch


class Started(Exception):
    """TORCS would start now: the folder's identity let the run through."""


def _copy(src, dst):
    for suffix in (".msgpack", ".json"):
        shutil.copy(src.with_suffix(suffix), dst.with_suffix(suffix))
    return dst


@pytest.fixture
def torcs_run(tmp_path, monkeypatch):
    """A run folder of the real TORCS sweep on copies of the shipped model and victim; ``TorcsSetup``
    (which starts TORCS) raises ``Started``."""
    def started(cfg):
        raise Started

    monkeypatch.setattr(torcs_cp, "TorcsSetup", started)
    model = _copy(zoo.CHECKPOINTS / "torcs/model", tmp_path / "model")
    victim = _copy(zoo.CHECKPOINTS / "torcs/victim_ddpg", tmp_path / "victim")
    cfg = torcs_cp.TorcsCPConfig(model=str(model), victim=str(victim), out=str(tmp_path)).effective()
    out = tmp_path / cfg.folder
    out.mkdir()
    (out / "results.json").write_text(json.dumps({"identity": torcs_cp.run_identity(cfg)}) + "\n")
    return cfg, out, model, victim


def test_torcs_resumes_an_unchanged_folder(torcs_run):
    cfg, out, *_ = torcs_run
    with pytest.raises(Started):
        torcs_cp.run_sweep(cfg, out)


@pytest.mark.parametrize("what,suffix", [("model", ".json"), ("model", ".msgpack"), ("victim", ".json"),
                                         ("victim", ".msgpack")])
def test_torcs_refuses_a_folder_whose_checkpoint_changed(torcs_run, what, suffix):
    """A manifest replaced (the arrays the same) is another checkpoint, as is another weights file."""
    cfg, out, model, victim = torcs_run
    f = {"model": model, "victim": victim}[what].with_suffix(suffix)
    if suffix == ".json":
        f.write_text(json.dumps({**json.loads(f.read_text()), "retrained": True}))
    else:
        f.write_bytes(f.read_bytes() + b"\0")
    before = (out / "results.json").read_bytes()
    with pytest.raises(RunMismatch, match=f"another configuration \\(a different {what}_sha256\\)"):
        torcs_cp.run_sweep(cfg, out)
    assert (out / "results.json").read_bytes() == before


def test_torcs_keeps_a_complete_identical_run(torcs_run, capsys):
    cfg, out, *_ = torcs_run
    done = {"identity": torcs_cp.run_identity(cfg), "complete": True, "table": [], "wall_s_this_run": 12.5}
    (out / "results.json").write_text(json.dumps(done) + "\n")
    before = (out / "results.json").read_bytes()
    assert torcs_cp.run_sweep(cfg, out) == done  # TORCS never starts
    assert (out / "results.json").read_bytes() == before and "already complete" in capsys.readouterr().out
