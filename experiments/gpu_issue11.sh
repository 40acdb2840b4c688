#!/usr/bin/env bash
# One bundled GPU call for issue 11: the determinism benchmark (model, then sim predictor) beside the MJX simulator-column
# sweeps (--together, resumable from .gpu_state/sims.tgz); every output under OUT as it goes
# usage (carry .whl and .gpu_state): bash experiments/gpu_issue11.sh OUT   (STATE: where sims.tgz is kept)
set -u
O=$1; S=${STATE:-$PWD/.gpu_state}
mkdir -p /tmp/g/r
[ -f "$S/sims.tgz" ] && tar xzf "$S/sims.tgz" -C /tmp/g
nvidia-smi --query-gpu=name,memory.used --format=csv > $O/gpu.txt
( export XLA_PYTHON_CLIENT_MEM_FRACTION=0.2
  python3 benchmarks/determinism.py --max-steps 300 --out $O/determinism_gpu.json > $O/determinism.log 2>&1
  python3 benchmarks/determinism.py --predictor sim --seeds 3 --max-steps 100 --out $O/determinism_gpu_sim.json >> $O/determinism.log 2>&1 ) &
SWEEP_ARGS=--together RUNS="hopper:sim walker2d:sim halfcheetah:sim" NO_BENCH=1 BUNDLE=$O/sims.tgz \
  bash experiments/gpu_cp_sweeps.sh /tmp/g > $O/sims_driver.log 2>&1
