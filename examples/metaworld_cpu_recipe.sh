#!/usr/bin/env bash
# CPU recipe on Meta-World: expert demos of a few easy tasks -> one text-conditioned PAD policy per
# execution mode (action queue; pose targets + controller) and LeRobot's diffusion policy of
# comparable size, all three trained at the same time for the same wall-clock budget -> lerobot-eval
# on every task -> one success table (Markdown, CSV, bar chart).
#
#   bash examples/metaworld_cpu_recipe.sh            # all stages: collect ~7 min, train 40, eval + diagnose ~23 (2 cores)
#   STAGES="eval table" EVAL_EPISODES=10 bash examples/metaworld_cpu_recipe.sh
#
# lerobot-eval renders every step twice at 480x480 (observation and video): on 2 cores without a GPU an
# env step costs ~0.3 s per env, so each 500-step episode that fails takes minutes. Hence 2 episodes
# per task by default; raise EVAL_EPISODES when you have the time or a GPU.
#
# Knobs (environment): TASKS, EPISODES (per task), MINUTES (training wall-clock per policy, all three
# at once on the machine's cores), PRESET (PAD's configs/pad_<PRESET>_metaworld_cpu*.json: tiny, the
# one a 2-core CPU trains in an hour, or small), EVAL_EPISODES (per task), EVAL_JOBS (evaluations run
# at once: lerobot-eval's sync envs render on one core each), IMAGE_SIZE (stored camera resolution; the
# CPU presets see 32 px, and every stored frame is decoded again for each delta timestamp), OUT.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 WANDB_MODE=disabled TOKENIZERS_PARALLELISM=false MUJOCO_GL=${MUJOCO_GL:-egl}
TASKS=${TASKS:-button-press-topdown-v3,drawer-close-v3,door-close-v3}
EPISODES=${EPISODES:-20}
MINUTES=${MINUTES:-40}
PRESET=${PRESET:-tiny}
EVAL_EPISODES=${EVAL_EPISODES:-2}
EVAL_JOBS=${EVAL_JOBS:-3}
IMAGE_SIZE=${IMAGE_SIZE:-64}
OUT=${OUT:-outputs/metaworld_cpu}
STAGES=${STAGES:-collect train eval diagnose table}
BIN=${BIN:-.venv/bin}
DATA=${DATA:-$OUT/data}
REPO=${REPO:-local/metaworld_cpu}
HELDOUT="$OUT/heldout"  # two more demos per task from other seeds, for the offline action error

has() { [[ " $STAGES " == *" $1 "* ]]; }

if has collect; then
    $BIN/lerobot-pad-collect-metaworld --tasks "$TASKS" --episodes_per_task "$EPISODES" --root "$DATA" \
        --repo_id "$REPO" --image_size "$IMAGE_SIZE" --workers 2
    $BIN/lerobot-pad-collect-metaworld --tasks "$TASKS" --episodes_per_task 2 --root "$HELDOUT" \
        --repo_id "$REPO"_heldout --image_size "$IMAGE_SIZE" --workers 2 --seed 100000
fi

train() {  # name, extra flags...: trains until MINUTES are spent, checkpointing every 100 steps
# (LeRobot saves no checkpoint when interrupted: the steps after the last one are lost)
    local name=$1; shift
    rm -rf "$OUT/train/$name"
    OMP_NUM_THREADS=1 timeout --signal=INT "$((MINUTES * 60))" $BIN/lerobot-train \
        --dataset.repo_id="$REPO" --dataset.root="$DATA" \
        --steps=1000000 --save_freq=100 --num_workers=1 --output_dir="$OUT/train/$name" "$@" \
        > "$OUT/train_$name.log" 2>&1 || true
    echo "$name: $(grep -o 'step:[0-9.K]*' "$OUT/train_$name.log" | tail -1), last checkpoint \
$(readlink "$OUT/train/$name/checkpoints/last" || echo none)"
}

# The diffusion policy uses every observation feature of the dataset, observation.environment_state
# (the 39-d sim state) included, which LeRobot's Meta-World env does not provide at evaluation: give it
# the camera and the robot state only, like PAD.
DP_INPUTS='{"observation.image": {"type": "VISUAL", "shape": [3, '$IMAGE_SIZE', '$IMAGE_SIZE']}, '\
'"observation.state": {"type": "STATE", "shape": [4]}}'

if has train; then
    mkdir -p "$OUT"
    train pad_action --config_path=configs/pad_${PRESET}_metaworld_cpu.json &
    train pad_pose --config_path=configs/pad_${PRESET}_metaworld_cpu_pose.json &
    train diffusion --policy.type=diffusion --policy.vision_backbone=resnet18 \
        --policy.down_dims="[32,64,128]" --policy.resize_shape="[64,64]" --policy.crop_ratio=1.0 \
        --policy.num_inference_steps=20 --policy.device=cpu --policy.push_to_hub=false \
        --policy.scheduler_warmup_steps=100 --dataset.use_imagenet_stats=false --batch_size=32 \
        --policy.input_features="$DP_INPUTS" --log_freq=200 --wandb.enable=false &
    wait
fi

if has eval; then
    for name in pad_action pad_pose diffusion; do
        ckpt="$OUT/train/$name/checkpoints/last/pretrained_model"
        [ -d "$ckpt" ] || { echo "no checkpoint for $name"; continue; }
        while [ "$(jobs -rp | wc -l)" -ge "$EVAL_JOBS" ]; do wait -n || true; done
        echo "evaluating $name on $TASKS ($EVAL_EPISODES episodes each): $OUT/eval_$name.log"
        OMP_NUM_THREADS=1 $BIN/python examples/eval_suite.py run --policy.path="$ckpt" --tasks "$TASKS" \
            --n_episodes "$EVAL_EPISODES" --batch_size "$EVAL_EPISODES" --name "$name" \
            --output_dir "$OUT/eval/$name" --policy.device=cpu \
            > "$OUT/eval_$name.log" 2>&1 || echo "eval of $name failed: see $OUT/eval_$name.log" &
    done
    wait
fi

if has diagnose; then  # offline, on the held-out demos vs model-free baselines: PAD's predicted poses and
    # frames, the diffusion policy's actions
    for name in pad_action pad_pose diffusion; do
        ckpt="$OUT/train/$name/checkpoints/last/pretrained_model"
        [ -d "$ckpt" ] || continue
        $BIN/python examples/evaluate_on_dataset.py --checkpoint "$ckpt" --dataset_root "$HELDOUT" \
            --repo_id "$REPO"_heldout --num_inference_steps 20 --max_frames 96 \
            --json "$OUT/diagnose_$name.json" | tee "$OUT/diagnose_$name.txt"
    done
fi

if has table; then
    results=()
    for name in pad_action pad_pose diffusion; do
        [ -f "$OUT/eval/$name/eval_info.json" ] && results+=("$name=$OUT/eval/$name")
    done
    if [ ${#results[@]} -eq 0 ]; then
        echo "no evaluation results in $OUT/eval: run the eval stage first (see $OUT/eval_*.log)" >&2
        exit 1
    fi
    $BIN/python examples/eval_suite.py table --results "${results[@]}" --output_dir "$OUT"
fi
