#!/usr/bin/env bash
# On one GPU: antagonists for N = 1..5 on several envs at once, one process per env, each training all
# its N together (antagonist_budgets.py --together: PPO vmapped over N, 5 x 2048 envs per jitted call).
#   bash experiments/train_all_antagonists.sh OUT_DIR STEPS_PER_N TRAIN_MINUTES ENV [ENV ...]
# Each process stops training after TRAIN_MINUTES of wall time (compile included) and then evaluates
# what it trained (20 test seeds, a' imposed and C&W, each beside its matched random-timing control), writing after every N:
# OUT_DIR/antagonist/ENV/results.{json,csv} + plot, the antagonists under OUT_DIR/checkpoints/ENV/,
# OUT_DIR/ENV.log (a line every 2 jitted calls, evaluation timings) and the training log
# OUT_DIR/*.log.jsonl.  ANTAGONIST_ARGS adds arguments (e.g. --no-evaluate: train only, then evaluate
# elsewhere with antagonist_budgets.py --eval-only).  The PPO states (10240 MJX states each) stay in /tmp: too big to bring back.
set -u
usage="usage: train_all_antagonists.sh OUT_DIR STEPS_PER_N TRAIN_MINUTES ENV [ENV ...]"
out=${1:?$usage}
steps=${2:?$usage}
mins=${3:?$usage}
shift 3
[ $# -ge 1 ] || { echo "$usage" >&2; exit 2; }
mkdir -p "$out"
export PYTHONUNBUFFERED=1
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-$(python3 -c "print(round(0.9 / $#, 2))")}
start=$SECONDS
for env in "$@"; do
  (
    python3 experiments/antagonist_budgets.py --env "$env" --total-steps "$steps" --max-minutes "$mins" \
      --set num_envs=2048 rollout_len=32 minibatches=32 iters_per_call=5 --out "$out/antagonist" \
      --checkpoints "$out/checkpoints/$env" --run-dir "/tmp/antagonist_runs_$env" --no-progress --log-every 2 ${ANTAGONIST_ARGS:-} \
      > "$out/$env.log" 2>&1
    echo "$env exit $? after $((SECONDS - start)) s"
    cp /tmp/antagonist_runs_"$env"/*.log.jsonl "$out/" 2>/dev/null
  ) &
done
wait
