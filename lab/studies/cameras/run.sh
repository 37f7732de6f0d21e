#!/bin/bash
# Which cameras to predict, on the generated SO-100-shaped data: both (the default), the front camera's
# future only (the wrist conditions), or the front camera alone. Equal CPU time per run
# (lerobot-pad-train --checkpoint_cpu_minutes), one thread, one pinned core per run, two runs at a time.
# Code: commit 8f66c63, frozen in /work/cams-src (PYTHONPATH).
set -u
export PYTHONPATH=/work/cams-src OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 HF_HUB_OFFLINE=1 WANDB_MODE=disabled TOKENIZERS_PARALLELISM=false
export LEROBOT_PAD_LATENT_CACHE=/work/exp/cams/latents
BIN=/work/main/.venv/bin
MINUTES=${MINUTES:-6}
cd /work/exp/cams
[ -f data/train/meta/info.json ] || $BIN/lerobot-pad-make-toy-dataset --robot so100 --root data/train --repo_id local/so100_train --episodes 24 --length 60 --seed 0 --overwrite
[ -f data/heldout/meta/info.json ] || $BIN/lerobot-pad-make-toy-dataset --robot so100 --root data/heldout --repo_id local/so100_heldout --episodes 6 --length 60 --seed 1 --overwrite
flags() {
  case $1 in
    both) echo "" ;;
    front_predicted) echo '--policy.predicted_cameras=["observation.images.front"]' ;;
    front_only) echo '--policy.cameras=["observation.images.front"]' ;;
  esac
}
one() {  # name seed core
  local name=$1 seed=$2 core=$3 out=runs/$1/seed$2
  if ! grep -qs "\"mark_minutes\": $MINUTES" $out/cpu_time.json; then
    rm -rf $out
    taskset -c $core $BIN/lerobot-pad-train --checkpoint_cpu_minutes=$MINUTES --config_path=/work/cams-src/lerobot_pad/configs/pad_robot.json \
      --policy.image_size=24 --batch_size=16 --dataset.repo_id=local/so100_train --dataset.root=data/train --num_workers=1 \
      --policy.device=cpu --steps=1000000 --log_freq=100 --seed=$seed --output_dir=$out $(flags $name) > logs_${name}_$seed.txt 2>&1
  fi
  local ck=$(ls -d $out/checkpoints/0*/pretrained_model | tail -1)
  [ -f $out/heldout.json ] || taskset -c $core $BIN/lerobot-pad-evaluate-dataset --checkpoint $ck --dataset_root data/heldout \
      --repo_id local/so100_heldout --max_frames 96 --json $out/heldout.json > logs_eval_${name}_$seed.txt 2>&1
}
queue() {  # core, then name:seed ...
  local core=$1; shift
  for job in "$@"; do one ${job%%:*} ${job##*:} $core; done
}
queue 0 both:1 front_only:1 front_predicted:2 both:3 front_only:3 &
queue 1 front_predicted:1 both:2 front_only:2 front_predicted:3 &
wait
echo finished
