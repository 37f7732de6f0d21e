#!/usr/bin/env bash
# Offline smoke run of the whole PAD path on a generated dataset (no downloads, CPU):
#   set up .venv (or $LEROBOT_PAD_VENV) -> write a tiny LeRobotDataset -> lerobot-train --policy.type=pad (tiny preset)
#   -> prediction quality on held-out episodes -> pictures of the imagined futures.
# Outputs go to $OUT (default outputs/quickstart_toy). STEPS (default 600) sets the training length.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export HF_HUB_OFFLINE=1 WANDB_MODE=disabled TOKENIZERS_PARALLELISM=false MUJOCO_GL=${MUJOCO_GL:-egl}
OUT=${OUT:-outputs/quickstart_toy}
STEPS=${STEPS:-600}
BIN=${LEROBOT_PAD_VENV:-.venv}/bin

echo "== 1/4 dataset: 16 episodes of a point robot reaching the corner its instruction names"
$BIN/lerobot-pad-make-toy-dataset --dataset.root="$OUT/data" --dataset.num_episodes=16 --overwrite

echo "== 2/4 train PAD (tiny preset, $STEPS steps) with LeRobot's own train loop on episodes 0-13"
rm -rf "$OUT/train"
$BIN/lerobot-train --policy.type=pad --policy.model_size=tiny --policy.device=cpu --policy.push_to_hub=false \
    --policy.loss_weight_ramp_steps=200 --policy.num_inference_steps=20 --policy.n_action_steps=4 \
    --dataset.repo_id=local/pad_toy --dataset.root="$OUT/data" --dataset.episodes="[0,1,2,3,4,5,6,7,8,9,10,11,12,13]" \
    --steps="$STEPS" --batch_size=32 --num_workers=0 --save_freq="$STEPS" --log_freq=100 \
    --output_dir="$OUT/train"
CKPT="$OUT/train/checkpoints/last/pretrained_model"

echo "== 3/4 predicted actions and frames vs the demonstrations on held-out episodes 14, 15"
$BIN/lerobot-pad-evaluate-dataset --policy.path="$CKPT" --dataset.root="$OUT/data" --dataset.episodes="[14,15]" \
    --policy.num_inference_steps=20 --max_frames 24 | tee "$OUT/prediction_quality.txt"

echo "== 4/4 what the model imagines on held-out episode 14"
$BIN/lerobot-pad-imagine --policy.path="$CKPT" --dataset.root="$OUT/data" --episode 14 --every 6 \
    --policy.num_inference_steps=20 --output_dir "$OUT/imagined"

echo
echo "checkpoint:        $CKPT"
echo "prediction quality: $OUT/prediction_quality.txt"
echo "imagined futures:  $OUT/imagined/ (PNG grids: current | k imagined frames, true frames below; MP4)"
