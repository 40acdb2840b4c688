#!/usr/bin/env bash
# One GPU call: the CP sweeps of the MuJoCo tasks (both predictors, budgets 1 2 3 5 10, the protocol's
# tuning/test seeds and matched controls) and the CP throughput benchmark, in parallel, tarring every
# finished file into OUT/bundle.tgz as it goes (a killed call still returns work).  Each sweep resumes
# from its results.json (SWEEP_ARGS adds sweep options, e.g. --together), so untarring a returned bundle into OUT and calling again continues.
#   bash experiments/gpu_cp_sweeps.sh OUT
set -u
out=${1:?usage: gpu_cp_sweeps.sh OUT}
bundle=${BUNDLE:-$out/bundle.tgz}
mkdir -p "$out/r"
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.1}
export XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_deterministic_ops=true"
export PYTHONUNBUFFERED=1
( while true; do tar czf "$bundle.tmp" -C "$out" r 2>/dev/null && mv "$bundle.tmp" "$bundle"; sleep 20; done ) &
tarloop=$!
pids=()
for spec in ${RUNS:-hopper:sim walker2d:sim halfcheetah:sim hopper:model walker2d:model halfcheetah:model}; do
  IFS=: read -r env pred <<< "$spec"
  python3 -m cpjax sweep --env "$env" --predictor "$pred" --budgets 1 2 3 5 10 --horizon-m 5 --action-set vertices \
    --out "$out/r/sweep_$pred" --no-progress --no-frames ${SWEEP_ARGS:-} > "$out/r/sweep_${env}_$pred.log" 2>&1 &
  pids+=($!)
done
if [ -z "${NO_BENCH:-}" ]; then
  python3 benchmarks/cp_throughput.py --ks 100,1000,10000,100000,1000000,10000000 --ms 2,3,5 --loop-candidates 100 \
    --matmul-size 8192 --memory-budget-mb 4096 --mjx-ks 100,1000,10000,100000 --mjx-loop-candidates 8 --cw-batch 4096 \
    --out "$out/r/cp_throughput_gpu.json" > "$out/r/cp_throughput.log" 2>&1 &
  pids+=($!)
fi
wait "${pids[@]}"
kill $tarloop 2>/dev/null
tar czf "$bundle" -C "$out" r
