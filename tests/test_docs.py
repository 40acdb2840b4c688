"""The documentation: the site builds strictly, the README's API block is the example the tests run,
the README keeps CI's test command, the docs' tables are the committed results, and no tracked file
reads as a diary of work."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
INSTALL = 'python -m pip install -e ".[dev]" && python experiments/sweep_delta.py'
TESTS = "XLA_FLAGS=--xla_force_host_platform_device_count=2 python -m pytest tests -n auto --dist loadfile"


def _readme_block(language: str, after: str) -> str:
    """The first fenced ``language`` block of the README after the heading ``after``."""
    tail = README[README.index(after):]
    m = re.search(rf"```{language}\n(.*?)```", tail, re.S)
    assert m, f"no {language} block after {after!r}"
    return m.group(1)


@pytest.mark.skipif(not all(importlib.util.find_spec(m) for m in ("mkdocs", "material", "mkdocstrings_handlers")),
                    reason="the docs tools (the dev extra: mkdocs-material, mkdocstrings[python]) are not installed")
def test_the_docs_site_builds_strictly(tmp_path):
    out = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "--site-dir", str(tmp_path)],
                         cwd=ROOT, capture_output=True, text=True, timeout=300,
                         env={**__import__("os").environ, "NO_MKDOCS_2_WARNING": "1"})
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    cli = (tmp_path / "cli" / "index.html").read_text()
    from cpjax.cli import VERBS

    for verb in VERBS:  # every verb's --help text, generated from its parser
        assert f"cpjax {verb}" in cli, verb
    assert "--budgets" in cli and "usage:" in cli
    api = (tmp_path / "api" / "index.html").read_text()
    assert "CriticalPoint" in api and "tune_and_test" in api


def test_the_readme_api_block_is_the_example_file():
    example = (ROOT / "examples" / "api_quickstart.py").read_text()
    body = example[example.index('"""', 3) + 4:]  # the file after its docstring
    assert _readme_block("python", "## The JAX API") == body


def test_the_readme_keeps_the_two_setup_commands_and_ci_runs_its_test_command():
    assert _readme_block("bash", "## Set-up") == f"{INSTALL}\n{TESTS}\n"
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert TESTS in ci


def test_the_readme_is_short():
    assert len(README.splitlines()) <= 200


def _tracked() -> list[Path]:
    names = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    return [ROOT / n for n in names if not n.startswith("tests/") and not n.endswith(".json") and (ROOT / n).is_file()]


DIARY = re.compile(r"session [0-9]+|this session|(GPU|device|machine)( was| were)? refused|refusals", re.I)
MONTHS = "January|February|March|April|May|June|July|August|September|October|November|December"
DATE = re.compile(rf"\b({MONTHS}) [0-9]{{1,2}}\b(?!\d)|\b[0-9]{{1,2}} ({MONTHS})\b")


def _text(path: Path) -> str | None:
    try:
        return path.read_text()
    except (UnicodeDecodeError, OSError):
        return None


def test_no_tracked_file_is_a_diary_of_work():
    hits = [f"{p.relative_to(ROOT)}: {m.group(0)!r}" for p in _tracked() if (t := _text(p)) is not None
            for m in DIARY.finditer(t)]
    assert hits == []
    assert not (ROOT / "NOTES.md").exists()


def test_no_dates_of_work_in_prose():
    allowed = {"CHANGELOG.md", "torcs/LICENSE"}  # version dates; the GPL's own text
    hits = [f"{p.relative_to(ROOT)}: {m.group(0)!r}" for p in _tracked() if str(p.relative_to(ROOT)) not in allowed
            and (t := _text(p)) is not None for m in DATE.finditer(t)]
    assert hits == []


def test_the_detectors_see_what_they_are_for():
    assert DIARY.search("as measured in Session 12") and DIARY.search("the GPU was refused")
    assert DATE.search("before the December 18 fixes") and DATE.search("on 18 December")
    assert not DATE.search("rebuilt in December 2026") and not DIARY.search("the study's sessions of training")


# ----------------------------------------------------------- the docs' tables are the committed results
def _p(x: float) -> str:
    return "< 1e-4" if x < 1e-4 else f"{x:.2g}"


def test_the_driving_cp_tables_equal_the_committed_json():
    docs = set((ROOT / "docs" / "results" / "driving.md").read_text().splitlines())
    for f in ("sweep_delta/driving", "sweep_delta_sim/driving", "sweep_delta/driving-discrete"):
        for r in json.loads((ROOT / "results" / f / "results.json").read_text())["table"]:
            a, c = r["attack"], r["control"]
            row = (f"| {r['budget']} | {r['delta']:g} | {a['return_mean']:.0f} ± {a['return_ci95']:.0f} | {a['crashed']} | "
                   f"{a['attacked_mean']:.2f} | {a['perturb_success_rate']:.2f} | {a['l2_mean']:.3f} | "
                   f"{c['return_mean']:.0f} ± {c['return_ci95']:.0f} | {c['crashed']} | {_p(r['p_crash'])} | "
                   f"{_p(r['p_return'])} | {a['damage_per_attack']:.0f} vs {c['damage_per_attack']:.0f} |")
            assert row in docs, (f, row)
            if f == "sweep_delta/driving" and r["budget"] <= 3:  # the README's main table
                short = (f"| {r['budget']} | {r['delta']:g} | {a['return_mean']:.0f} ± {a['return_ci95']:.0f} | "
                         f"{a['crashed']} | {a['attacked_mean']:.2f} | {c['return_mean']:.0f} ± {c['return_ci95']:.0f} | "
                         f"{c['crashed']} | {_p(r['p_crash'])} |")
                assert short in README, short


@pytest.mark.parametrize("task", ["driving", "hopper", "walker2d", "halfcheetah"])
def test_the_antagonist_tables_equal_the_committed_json(task):
    page = (ROOT / "docs" / "results" / ("driving.md" if task == "driving" else "mujoco.md")).read_text()
    start = page.index(f"`results/antagonist/{task}/`")
    lines = page[start:start + 6000].splitlines()
    rows = json.loads((ROOT / "results" / "antagonist" / task / "results.json").read_text())["table"]
    for r in rows:
        ev = {"force": "force", "cw": "cw" if task == "driving" else "C&W"}[r["evaluation"]]
        line = next(x for x in lines if x.startswith(f"| {r['budget']} | {ev} |"))
        for cell in (f"{r['return_mean']:.0f} ± {r['return_ci95']:.0f}", f"{r['attacked_mean']:.2f}",
                     f"{r['control_return_mean']:.0f} ± {r['control_return_ci95']:.0f}"):
            assert f"| {cell} |" in line, (task, r["budget"], ev, cell, line)


def test_the_mujoco_cp_table_rows_are_the_collated_table():
    collated = set((ROOT / "results" / "cp_mujoco" / "table.md").read_text().splitlines())
    rows = [x for x in (ROOT / "docs" / "results" / "mujoco.md").read_text().splitlines()
            if re.match(r"\| (hopper|walker2d|halfcheetah) \| model \|", x)]
    assert len(rows) == 15 and all(r in collated for r in rows)


def test_the_your_agent_cp_table_equals_the_committed_json():
    page = (ROOT / "docs" / "results" / "your-agent.md").read_text()
    res = json.loads((ROOT / "results" / "sweep_delta_sb3" / "gymnax:CartPole-v1" / "results.json").read_text())
    assert res["complete"] and res["victim"]["source"] == "sb3" and len(res["table"]) == 4
    for r in res["table"]:
        a, c = r["attack"], r["control"]
        row = (f"| {r['budget']} | {r['delta']:g} | {a['return_mean']:.0f} ± {a['return_ci95']:.0f} | {a['crashed']} | "
               f"{a['attacked_mean']:.2f} | {a['perturb_success_rate']:.2f} | {a['l2_mean']:.3f} | "
               f"{c['return_mean']:.0f} ± {c['return_ci95']:.0f} | {c['crashed']} | {_p(r['p_crash'])} | "
               f"{_p(r['p_return'])} | {a['damage_per_attack']:.0f} vs {c['damage_per_attack']:.0f} |")
        assert row in page.splitlines(), row
    cfg = res["config"]
    command = " ".join(page.split("```bash\n")[1].split("```")[0].replace("\\\n", " ").split())
    assert f"--n {cfg['n']} --m {cfg['m']} --deltas {' '.join(f'{d:g}' for d in cfg['deltas'])}" in command
    assert f"--budgets {' '.join(map(str, cfg['budgets']))}" in command and cfg["predictor"] == "sim"
