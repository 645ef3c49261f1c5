#!/bin/bash
# Issue 20's table: the generated moving scene at amplitudes 0, 0.5 and 1
# (100 train views at 128 px, the validation rig's 25 test views), the
# static instant_ngp against nerfies for the same training time, and the
# ablations at amplitude 1. Each: train --seconds $SECS, eval --split test.
set -e
SECS=${SECS:-180}
BIN=${BIN:-./target/release/vknerf}
OUT=${OUT:-out/bench20}
mkdir -p $OUT
for A in 0 0.5 1; do
  [ -f $OUT/mov_$A/transforms_train.json ] || $BIN generate --motion-amplitude $A --out $OUT/mov_$A > /dev/null
done
run() { # tag amplitude preset extra...
  local tag=$1 A=$2 preset=$3; shift 3
  $BIN train --data $OUT/mov_$A --out $OUT/$tag --seconds $SECS --eval-every 0 --preset $preset "$@" > $OUT/$tag.train.log 2>&1
  $BIN eval --checkpoint $OUT/$tag/checkpoint.safetensors --data $OUT/mov_$A --split test --out $OUT/$tag/test > $OUT/$tag.eval.log 2>&1
  echo "$tag | A=$A | $preset $* | $(grep 'steps in' $OUT/$tag.train.log) | $(grep '^mean' $OUT/$tag.eval.log) | $(grep '^depth' $OUT/$tag.eval.log)"
}
run a1_static 1 instant_ngp
run a1_nerfies 1 nerfies
run a05_nerfies 0.5 nerfies
run a05_static 0.5 instant_ngp
run a0_static 0 instant_ngp
run a0_nerfies 0 nerfies
run a1_no_elastic 1 nerfies --elastic 0
run a1_no_window 1 nerfies --warp-window-steps 0
run a1_translation 1 nerfies --warp translation
