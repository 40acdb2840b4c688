#!/usr/bin/env bash
# The Atari pixel victims on a GPU machine (16 CPU cores for ALE's threads), resumable across calls:
# each call trains for MINUTES, saves the training state under runs/atari (carry it back into the
# next call) and exports the victim with its 20 greedy test games.
# usage: bash experiments/gpu_atari_victims.sh OUT [MINUTES] [GAMES]
set -u
OUT=$1; MINUTES=${2:-7}; GAMES=${3:-pong}
mkdir -p "$OUT" runs/atari
for game in $GAMES; do
  python -m cpjax train-atari --game "$game" --set num_envs=32 minibatches=8 --threads 16 --run-dir runs/atari \
    --resume --max-minutes "$MINUTES" --out "$OUT/victim_$game" --overwrite --no-progress --log-every 10 \
    > "$OUT/train_$game.log" 2>&1
  echo "$game rc=$?" >> "$OUT/train_$game.log"
  tar -czf "$OUT/atari_state.tgz" runs/atari
done
