#!/usr/bin/env bash
# Train every shipped victim in parallel on one accelerator (each process gets a slice of its memory).
#   bash experiments/train_all_victims.sh OUT_DIR [STEPS_SCALE]
# Writes OUT_DIR/<env>/victim_<algo>.{msgpack,json} and OUT_DIR/<env>_<algo>.log; copy the victims into
# cpjax/checkpoints/ to ship them.  STEPS_SCALE (default 1) multiplies every run's env steps.
set -u
out=${1:?usage: train_all_victims.sh OUT_DIR [STEPS_SCALE]}
scale=${2:-1}
mkdir -p "$out"
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.12}
export PYTHONUNBUFFERED=1
run() {  # env algo steps [extra args...]
  local env=$1 algo=$2 steps=$3; shift 3
  local s; s=$(python3 -c "print(int($steps * $scale))")
  mkdir -p "$out/$env"
  python3 experiments/train_victim.py --env "$env" --algo "$algo" --total-steps "$s" \
    --out "$out/$env/victim_$algo" --run-dir "$out/runs" --no-progress "$@" > "$out/${env}_${algo}.log" 2>&1
  echo "$env $algo exit $?"
}
run driving ddpg 2000000 &
run driving-discrete ppo 8000000 &
run inverted_pendulum ppo 2000000 &
run hopper ppo 20000000 &
run halfcheetah ppo 20000000 &
run walker2d ppo 20000000 &
wait
