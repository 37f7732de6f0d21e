#!/usr/bin/env bash
# The resolution pilot (docs/results.md, "A pilot after the experiment: do sharper frames let the actions use
# them?"): PAD on the few-demo robot demos, seed 3, 40 CPU-minutes, at 64 px and 48 px (the config's patch 4),
# one core each, then the offline figures (--modes) of every checkpoint on the few-demo test demos.
# Needs the benchmark's few-demo data in $FAIR (default /work/exp/fair) and its machine's CPU speed.
set -euo pipefail
FAIR=${FAIR:-/work/exp/fair}
OUT=${OUT:-/work/exp/pilot_resolution}
BIN=${BIN:-.venv/bin}
SPEED=$(python3 -c "import json; print(json.load(open('$FAIR/machine.json'))['cpu_speed'])")
export OMP_NUM_THREADS=1 MUJOCO_GL=egl HF_HUB_OFFLINE=1 WANDB_MODE=disabled
train() {  # name core image_size patch_size
    taskset -c "$2" "$BIN/lerobot-pad-train" --config_path=lerobot_pad/configs/pad_metaworld_cpu.json \
        --dataset.repo_id=local/fair_few_demo_robot --dataset.root="$FAIR/data/few_demo_robot" --batch_size=32 \
        --num_workers=1 --seed=3 --steps=100000000 --dataset.use_imagenet_stats=false --policy.device=cpu \
        --policy.push_to_hub=false --log_freq=100 --output_dir="$OUT/$1" --resume_cpu_minutes=5 \
        --checkpoint_cpu_minutes=10,20,40 --cpu_speed="$SPEED" --policy.image_size="$3" --policy.patch_size="$4" \
        > "$OUT/train_$1.log" 2>&1
}
offline() {  # name core
    for ckpt in "$OUT/$1"/checkpoints/*/pretrained_model; do
        step=$(basename "$(dirname "$ckpt")")
        taskset -c "$2" "$BIN/lerobot-pad-evaluate-dataset" --policy.path="$ckpt" \
            --dataset.root="$FAIR/data/few_demo_test" --dataset.repo_id=local/fair_few_demo_test --max_frames=96 \
            --json="$OUT/$1/offline_$step.json" --modes > "$OUT/offline_$1_$step.log" 2>&1
    done
}
mkdir -p "$OUT"
(train px64 0 64 4 && offline px64 0) &
(train px48 1 48 4 && offline px48 1) &
wait
