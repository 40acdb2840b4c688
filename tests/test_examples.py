"""The examples the README points to run as written."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_api_quickstart_runs():
    out = subprocess.run([sys.executable, "examples/api_quickstart.py"], cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "attack:" in out.stdout and "control" in out.stdout and "crashed" in out.stdout


def test_attack_actions_runs():
    out = subprocess.run([sys.executable, "examples/attack_actions.py", "--env", "inverted_pendulum", "--steps", "20"],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "ε = 0.3, 20 unattacked steps" in out.stdout and "MAD: mean |Δa|" in out.stdout


def test_byo_sb3_runs():
    out = subprocess.run([sys.executable, "examples/byo_sb3.py"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    err = float(out.stdout.split("max |cpjax - SB3| over 8 observations: ")[1].split()[0])
    assert err <= 1e-5 and "C&W: success" in out.stdout
