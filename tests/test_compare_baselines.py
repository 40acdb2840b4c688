"""The baselines study: input checks and a tiny end-to-end run under the protocol."""

import json

import pytest

from cpjax.studies.baselines import CompareBaselinesConfig as C, run_baselines


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="unknown methods \\['fgsm'\\]"):
        C(methods=("cp", "fgsm"))
    with pytest.raises(ValueError, match="--ks values must be >= 1"):
        C(ks=(0, 5))
    with pytest.raises(ValueError, match="--betas values must be in \\[0, 1\\]"):
        C(betas=(1.5,))
    with pytest.raises(ValueError, match="unknown env 'pacman'"):
        C(env="pacman")
    with pytest.raises(ValueError, match="N=3, M=2"):
        C(n=3, m=2)
    with pytest.raises(ValueError, match="--tune-seeds must be >= 1"):
        C(tune_seeds=0)


def test_every_method_is_tuned_on_tuning_seeds_and_has_its_control(tmp_path):
    cfg = C(out=str(tmp_path), methods=("uniform", "random", "fgsm_every_step"), tune_seeds=2, test_seeds=2,
            max_steps=30, ks=(5, 10), ps=(0.1,), epss=(0.01,), cw_steps=5, cw_search=1, progress=False)
    res = run_baselines(cfg)
    assert (tmp_path / "driving" / "results.json").exists() and (tmp_path / "driving" / "baselines.png").exists()
    assert json.loads((tmp_path / "driving" / "results.json").read_text(), parse_constant=pytest.fail) == res
    for method in ("uniform", "random"):
        r = res["results"][method]
        assert [t["knob"] for t in r["tuning"]] == list(getattr(cfg, {"uniform": "ks", "random": "ps"}[method]))
        assert {x["seed"] for x in r["test"]} == set(res["seeds"]["test"])
        assert r["comparison"]["control_attacked_matches"] == 2
    assert res["results"]["fgsm_every_step"]["control"] == []
    assert set(res["seeds"]["tune"]).isdisjoint(res["seeds"]["test"])
