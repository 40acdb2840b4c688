import json

import pytest

from cpjax.protocol.study import select_best
from cpjax.protocol.sweep import RunMismatch, SweepConfig, run_sweep


def _cfg(out, **kw):
    base = dict(out=str(out), tune_seeds=2, test_seeds=2, budgets=(1,), deltas=(0.02, 1.0), max_steps=30,
                cw_steps=5, cw_search=1, action_set_size=11, progress=False)
    base.update(kw)
    return SweepConfig(**base)


def test_sweep_writes_results_compiles_once_resumes_and_is_deterministic(tmp_path, capsys):
    res = run_sweep(_cfg(tmp_path))
    d = tmp_path / "driving"
    assert (d / "results.json").exists() and (d / "results.csv").exists() and (d / "sweep.png").exists()
    # the reference (tuning and test seeds share a batch size) and the whole Δ grid: one compile each
    assert res["compiles_this_run"] == {"none": 1, "attack": 1, "control": 1}
    b = res["budgets"]["1"]
    assert [t["knob"] for t in b["tuning"]] == [0.02, 1.0]
    # the chosen Δ is the protocol's pick from the tuning summaries (not merely one of the grid's)
    assert b["chosen"] == [0.02, 1.0][select_best([t["summary"] for t in b["tuning"]])]
    assert {r["seed"] for r in b["test"]} == {0, 1} and {r["seed"] for r in b["control"]} == {0, 1}
    assert set(res["seeds"]["tune"]).isdisjoint(res["seeds"]["test"])
    json.loads((d / "results.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    # an identical re-run of a complete run: nothing recomputed, the first run's record (its wall time,
    # device and compile counts) kept byte for byte, and said so
    before = (d / "results.json").read_bytes()
    capsys.readouterr()
    res2 = run_sweep(_cfg(tmp_path))
    assert res2 == res and (d / "results.json").read_bytes() == before
    assert "already complete" in capsys.readouterr().out
    # another budget list is another configuration: refused, never mixed
    with pytest.raises(RunMismatch, match="config"):
        run_sweep(_cfg(tmp_path, budgets=(1, 2)))
    # same seed, same numbers
    res3 = run_sweep(_cfg(tmp_path / "again"))
    assert res3["budgets"] == res["budgets"]


def test_a_retrained_checkpoint_never_resumes_old_rows(tmp_path):
    import shutil

    from cpjax import zoo

    victim = zoo.resolve(None, "driving", "victim")
    mine = tmp_path / "victim"
    for suffix in (".msgpack", ".json"):
        shutil.copy(victim.with_suffix(suffix), mine.with_suffix(suffix))
    cfg = _cfg(tmp_path / "out", victim=str(mine), budgets=(1,), deltas=(1.0,))
    run_sweep(cfg)
    manifest = json.loads(mine.with_suffix(".json").read_text())
    manifest["retrained"] = True  # the same path, other contents
    mine.with_suffix(".json").write_text(json.dumps(manifest))
    with pytest.raises(RunMismatch, match="victim_sha256"):
        run_sweep(cfg)


def test_bad_sweep_input_is_named():
    with pytest.raises(ValueError, match="N=4, M=3"):
        SweepConfig(n=4, m=3)
    with pytest.raises(ValueError, match="delta"):
        SweepConfig(deltas=(0.1, -1.0))
    with pytest.raises(ValueError, match="unknown env 'nope'"):
        SweepConfig(env="nope")
    with pytest.raises(ValueError, match="budgets"):
        SweepConfig(budgets=(-1,))
    with pytest.raises(ValueError, match="action_set_size"):
        SweepConfig(action_set_size=1)
    with pytest.raises(ValueError, match="tune_seeds"):
        SweepConfig(tune_seeds=0)


def test_sweep_defaults_follow_the_env():
    from cpjax.divergences import DELTA_GRIDS, default_deltas

    drive = SweepConfig().effective()
    assert (drive.max_steps, drive.action_set, drive.deltas) == (400, "steering", DELTA_GRIDS["driving"])
    hop = SweepConfig(env="hopper").effective()
    assert (hop.max_steps, hop.action_set, hop.deltas) == (1000, "vertices", DELTA_GRIDS["hopper"])
    assert SweepConfig(env="driving-discrete").effective().action_set == "grid"
    assert SweepConfig(env="hopper", max_steps=50, deltas=(0.3,)).effective().deltas == (0.3,)
    quick = SweepConfig(env="hopper", quick=True).effective()
    assert quick.test_seeds == 3 and set(quick.deltas) < set(DELTA_GRIDS["hopper"]) and len(quick.deltas) == 4
    assert default_deltas("Walker2d-v4") == DELTA_GRIDS["walker2d"]
    with pytest.raises(ValueError, match="no default Δ grid for env 'ant'"):
        default_deltas("ant")


def test_compare_with_the_committed_reference(tmp_path):
    from cpjax.protocol.sweep import compare_with_reference

    ref = run_sweep(_cfg(tmp_path / "ref", budgets=(1, 2), deltas=(1.0,)))
    mine = run_sweep(_cfg(tmp_path / "mine", budgets=(1,), deltas=(1.0,)))
    lines = compare_with_reference(mine, tmp_path / "ref")
    assert "same configuration" in lines[0] and len(lines) == 2
    assert f"return {ref['table'][0]['attack']['return_mean']:.1f} (reference" in lines[1]
    other = run_sweep(_cfg(tmp_path / "other", budgets=(1,), deltas=(1.0,), m=4))
    assert "not comparable" in compare_with_reference(other, tmp_path / "ref")[0]


def test_controls_and_warmup_are_checked_and_join_the_identity_only_when_set():
    from cpjax.studies.baselines import CompareBaselinesConfig

    old = SweepConfig().numbers()
    assert "controls" not in old and "warmup_steps" not in old  # runs made before the options still resume
    new = SweepConfig(controls=("random", "block", "first"), warmup_steps=100).numbers()
    assert new["controls"] == ("random", "block", "first") and new["warmup_steps"] == 100
    for cls in (SweepConfig, CompareBaselinesConfig):
        with pytest.raises(ValueError, match="--controls must hold random"):
            cls(controls=("block",))
        with pytest.raises(ValueError, match="--controls must hold random"):
            cls(controls=("random", "late"))
        with pytest.raises(ValueError, match="--warmup-steps is for the driving envs"):
            cls(env="hopper", warmup_steps=10)
        with pytest.raises(ValueError, match="--warmup-steps must be an int >= 0"):
            cls(warmup_steps=-1)
