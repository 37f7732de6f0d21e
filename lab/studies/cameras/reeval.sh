#!/bin/bash
# The offline figures again with per-camera image figures (lerobot-pad-evaluate-dataset of the main code,
# which predicts the same as the frozen code for these shared-noise checkpoints), two at a time, pinned.
set -u
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 HF_HUB_OFFLINE=1 TOKENIZERS_PARALLELISM=false
BIN=/work/main/.venv/bin
cd /work/exp/cams
one() {
  local out=$1 core=$2 ck=$(ls -d $1/checkpoints/0*/pretrained_model | tail -1)
  [ -f $out/heldout_cameras.json ] || taskset -c $core $BIN/lerobot-pad-evaluate-dataset --policy.path=$ck \
    --dataset.root=data/heldout --dataset.repo_id=local/so100_heldout --max_frames 96 --json $out/heldout_cameras.json > $out/eval_cameras.log 2>&1
}
runs=(runs/*/seed*)
for i in "${!runs[@]}"; do
  one ${runs[$i]} $((i % 2)) &
  if (( i % 2 == 1 )); then wait; fi
done
wait
echo finished
