#!/usr/bin/env bash
# Meta-World quickstart, offline on a CPU:
#   set up .venv (or $LEROBOT_PAD_VENV) -> collect expert demos of one easy task through LeRobot's Meta-World env
#   -> lerobot-train --policy.type=pad (compact preset) -> lerobot-eval -> pictures of the imagined futures.
# Outputs go to $OUT (default outputs/quickstart_metaworld). Knobs: TASK, EPISODES, STEPS, EVAL_EPISODES.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export HF_HUB_OFFLINE=1 WANDB_MODE=disabled TOKENIZERS_PARALLELISM=false MUJOCO_GL=${MUJOCO_GL:-egl}
OUT=${OUT:-outputs/quickstart_metaworld}
TASK=${TASK:-button-press-topdown-v3}
EPISODES=${EPISODES:-20}
STEPS=${STEPS:-2000}
EVAL_EPISODES=${EVAL_EPISODES:-3}
BIN=${LEROBOT_PAD_VENV:-.venv}/bin
start=$(date +%s)

echo "== 1/4 collect $EPISODES expert demos of $TASK (resumes if $OUT/data exists)"
$BIN/lerobot-pad-collect-metaworld --tasks "$TASK" --episodes_per_task "$EPISODES" --dataset.root="$OUT/data" \
    --dataset.repo_id=local/quickstart_metaworld --image_size 64 --workers 2

echo "== 2/4 train PAD (compact preset, $STEPS steps) with LeRobot's own train loop"
rm -rf "$OUT/train"
$BIN/lerobot-train --config_path=configs/pad_metaworld_cpu.json \
    --dataset.repo_id=local/quickstart_metaworld --dataset.root="$OUT/data" \
    --steps="$STEPS" --save_freq="$STEPS" --num_workers=2 --output_dir="$OUT/train"
CKPT="$OUT/train/checkpoints/last/pretrained_model"

echo "== 3/4 lerobot-eval, $EVAL_EPISODES episodes of $TASK (one after another: a success ends its episode early)"
rm -rf "$OUT/eval"
$BIN/lerobot-eval --policy.path="$CKPT" --policy.device=cpu --env.type=metaworld --env.task="$TASK" \
    --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size=1 \
    --output_dir="$OUT/eval"

echo "== 4/4 what the model imagines: a demo episode and the first 120 steps of a rollout"
$BIN/lerobot-pad-imagine --policy.path="$CKPT" --dataset.root="$OUT/data" --episode 0 --every 12 \
    --output_dir "$OUT/imagined/dataset"
$BIN/lerobot-pad-imagine --policy.path="$CKPT" --env.task="$TASK" --max_steps 120 \
    --output_dir "$OUT/imagined/rollout"

success=$($BIN/python -c "import json; print(round(json.load(open('$OUT/eval/eval_info.json'))['overall']['pc_success'], 1))")
echo
echo "success rate on $TASK: $success% over $EVAL_EPISODES episodes ($(( ($(date +%s) - start) / 60 )) min in all)"
echo "demos:             $OUT/data"
echo "checkpoint:        $CKPT"
echo "evaluation:        $OUT/eval/eval_info.json and $OUT/eval/videos/"
echo "imagined futures:  $OUT/imagined/ (PNG grids: current | k imagined frames, true frames below; MP4s)"
