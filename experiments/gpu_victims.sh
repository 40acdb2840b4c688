#!/usr/bin/env bash
# One GPU call: train MuJoCo PPO victims in parallel, several configurations per task, and tar every
# finished victim and log into OUT/bundle.tgz as it goes (a killed call still returns work).
#   bash experiments/gpu_victims.sh OUT MAX_MINUTES
# Variant "sb3": SB3-like updates per sample (256 envs x 128 steps, 10 epochs, 32 minibatches, no
# value clipping); variant "brax": many envs (1024 x 64, 4 epochs, no value clipping).
# The training state goes into the bundle too: untar a returned bundle into OUT and the next call
# resumes each run where it stopped.
set -u
out=${1:?usage: gpu_victims.sh OUT MAX_MINUTES}
mins=${2:-7.5}
bundle=${BUNDLE:-$out/bundle.tgz}
mkdir -p "$out/v"
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.12}
export PYTHONUNBUFFERED=1
sb3="num_envs=256 rollout_len=128 epochs=10 minibatches=32 clip_value=False anneal_lr=True"
brax="num_envs=1024 rollout_len=64 epochs=4 minibatches=32 clip_value=False anneal_lr=True"
ddisc="num_envs=1024 rollout_len=64 minibatches=16 iters_per_call=5"
run() {  # name env variant
  local name=$1 env=$2 v=$3
  mkdir -p "$out/v/$name"
  python3 experiments/train_victim.py --env "$env" --algo ppo --out "$out/v/$name/victim_ppo" \
    --run-dir "$out/v/$name/run" --resume --overwrite --no-progress --log-every 10 --max-minutes "$mins" \
    --total-steps "${STEPS:-100000000}" --set ${!v} > "$out/v/$name.log" 2>&1
  echo "$name exit $?" >> "$out/v/exits.txt"
}
( while true; do tar czf "$bundle.tmp" -C "$out" v 2>/dev/null && mv "$bundle.tmp" "$bundle"; sleep 20; done ) &
tarloop=$!
pids=()
for spec in ${RUNS:-hopper_sb3:hopper:sb3 walker2d_sb3:walker2d:sb3 halfcheetah_sb3:halfcheetah:sb3 hopper_brax:hopper:brax walker2d_brax:walker2d:brax driving-discrete:driving-discrete:ddisc}; do
  IFS=: read -r name env v <<< "$spec"
  run "$name" "$env" "$v" &
  pids+=($!)
done
wait "${pids[@]}"
kill $tarloop 2>/dev/null
tar czf "$bundle" -C "$out" v
