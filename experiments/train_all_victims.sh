#!/usr/bin/env bash
# Train the GPU-sized victims in parallel on one accelerator (each process gets a slice of its memory).
#   bash experiments/train_all_victims.sh OUT_DIR [MAX_MINUTES]
# Writes OUT_DIR/<env>/victim_<algo>.{msgpack,json} and OUT_DIR/<env>_<algo>.log; copy the victims into
# cpjax/checkpoints/ to ship them.  Each run stops after MAX_MINUTES (default 5.5) of wall time and is
# then evaluated over 20 seeds.  (The driving DDPG victim trains on a CPU in ~3 minutes; see README.)
set -u
out=${1:?usage: train_all_victims.sh OUT_DIR [MAX_MINUTES]}
mins=${2:-5.5}
mkdir -p "$out"
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.15}
export PYTHONUNBUFFERED=1
run() {  # env algo [extra args...]
  local env=$1 algo=$2; shift 2
  mkdir -p "$out/$env"
  python3 experiments/train_victim.py --env "$env" --algo "$algo" --out "$out/$env/victim_$algo" \
    --run-dir /tmp/victim_runs --no-progress --log-every 5 --max-minutes "$mins" "$@" > "$out/${env}_${algo}.log" 2>&1
  echo "$env $algo exit $?"
}
run driving-discrete ppo --total-steps 20000000 --set num_envs=1024 rollout_len=64 minibatches=16 iters_per_call=5 &
run inverted_pendulum ppo --total-steps 5000000 &
run hopper ppo &
run halfcheetah ppo &
run walker2d ppo &
wait
