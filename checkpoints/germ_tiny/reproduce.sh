#!/usr/bin/env bash
# Recreates the committed checkpoint's last training run (PROVENANCE.md, step 8) on a fresh
# clone and evaluates it on the checkpoint's own seen episodes:
#   1. the data: bags/v28 (go_avoid left out: step 8 does not read it) and bags/v40 (go_avoid
#      passing on the left), every episode seeded, so the counts match PROVENANCE.md;
#   2. the starting model, step 6's (git history);
#   3. 1500 training steps (the frozen-feature cache fills on the way);
#   4. `germ eval` on the 100 episodes of eval/seen_1m and `germ compare` against them.
# Every stage resumes when run again (collection skips finished episodes, training --resume,
# evaluation is redone).  About 2 h on 2 cores (forty-third session, AMD EPYC): setup 2 min,
# collection 42 min, frozen-feature caching 18 min, training 35-45 min, evaluation 7 min; the
# forty-fifth session's collection took 25 min (the same 2310 episodes), the caching 12 min with 2 threads.
# Its weights need not equal the committed ones: the forty-third session's run (2 threads) made
# 55 % of the 100 against 59 %, the forty-fourth's (this default, 1 thread, its bags and frozen
# cache already there: 28 min of training beside another run, 7 min of evaluation) 60 %, 6 / 7
# paired; docs/results.md.  Expect the committed evaluation's level, not each of its episodes.
# Usage: checkpoints/germ_tiny/reproduce.sh [OUT] (default runs/repro; bags go under bags/v28
# and bags/v40, shared with other runs); THREADS (default 1, as the recorded run), WORKERS.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
OUT="${1:-runs/repro}"
WORKERS="${WORKERS:-2}"
THREADS="${THREADS:-1}"
germ() { "$ROOT/germ" "$@"; }

echo "== 1. data"
G="--gaits trotting,bounding --workers $WORKERS"
V28="$G --drop-families go_avoid"
germ collect --driver expert    --episodes 400 --seed 0      $V28 --out bags/v28/demo
germ collect --driver perturbed --episodes 130 --seed 500000 $V28 --out bags/v28/auto
germ collect --driver expert    --episodes 400 --seed 100000 $V28 --out bags/v28/demo2
germ collect --driver perturbed --episodes 130 --seed 600000 $V28 --out bags/v28/auto2
germ collect --driver expert    --episodes 800 --seed 200000 $V28 --out bags/v28/demo3
germ collect --driver dart --dart-scale 0.5 --dart-delay 0 --families go_avoid,distinguish,stop \
  --episodes 450 --seed 900000 $V28 --out bags/v28/dart2
L="$G --families go_avoid --avoid-side left"
germ collect --driver expert    --episodes 320 --seed 340000 $L --out bags/v40/left_demo
germ collect --driver perturbed --episodes 52  --seed 540000 $L --out bags/v40/left_auto
germ collect --driver dart --dart-scale 0.5 --dart-delay 0 --episodes 150 --seed 940000 $L --out bags/v40/left_dart

echo "== 2. the starting model: step 6's, from git history"
INIT="$OUT/init"
if [ ! -f "$INIT/model.safetensors" ]; then
  mkdir -p "$INIT"
  for f in model.safetensors config.json; do
    git show "c04da9b^:checkpoints/germ_tiny/$f" > "$INIT/$f.part" && mv "$INIT/$f.part" "$INIT/$f"
  done
fi

echo "== 3. training (step 8)"
RUN="$OUT/left"
RESUME=()
[ -f "$RUN/latest.json" ] && RESUME=(--resume)  # a killed run continues
F=go_to,stop,distinguish,go_through
germ train --model germ --alpha 30 --init "$INIT" \
  --data bags/v28/demo@$F --data bags/v28/demo2@$F --data bags/v28/demo3@$F --data bags/v28/auto@$F \
  --data bags/v28/auto2@$F --data bags/v28/dart2@$F \
  --data bags/v40/left_demo --data bags/v40/left_auto --data bags/v40/left_dart --demo-ratio 0.7569 \
  --batch-size 32 --lr 2e-4 --threads "$THREADS" --frozen-cache "$OUT/frozen_cache.safetensors" \
  --grounding-weight 1.0 --steps 1500 --keyframe-weight 10 --save-every 250 --cache-episodes 3400 \
  --neighbour-bins 16 --gamma 0.999 --out "$RUN" "${RESUME[@]}"

echo "== 4. evaluation on the checkpoint's 100 seen episodes"
germ eval --checkpoint "$RUN" --episodes-file checkpoints/germ_tiny/eval/seen_1m/episodes.jsonl \
  --workers "$WORKERS" --videos 0 --out "$OUT/eval_seen_1m"
germ compare --a checkpoints/germ_tiny/eval/seen_1m --b "$OUT/eval_seen_1m"
