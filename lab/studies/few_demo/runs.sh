set -uo pipefail
export PYTHONPATH=/work/pilot-src MUJOCO_GL=egl HF_HUB_OFFLINE=1 WANDB_MODE=disabled OMP_NUM_THREADS=1 TOKENIZERS_PARALLELISM=false
B=/work/main/.venv/bin
CFG=/work/pilot-src/lerobot_pad/configs/pad_metaworld_cpu.json
ROBOT=(--dataset.repo_id=local/fair_tuning --dataset.root=/work/exp/fair/data/tuning "--dataset.episodes=[0,1,2,20,21,22,40,41,42]")
MIX=(--dataset.repo_id=local/few_mix --dataset.root=/work/exp/few/mix)
COMMON=(--config_path=$CFG --batch_size=32 --num_workers=1 --seed=1 --steps=100000000 --log_freq=100
        --policy.device=cpu --policy.push_to_hub=false --checkpoint_cpu_minutes=5,10)
run() {  # name, flags...
  local name=$1; shift
  if [ -f train/$name/cpu_time.json ] && grep -q '"mark_minutes": 10' train/$name/cpu_time.json; then echo "done: $name"; return; fi
  rm -rf train/$name
  echo "$(date +%T) train $name"
  $B/lerobot-pad-train "${COMMON[@]}" "$@" --output_dir=train/$name > logs/$name.log 2>&1 || echo "FAILED $name"
}
mkdir -p logs train
run robot_only "${ROBOT[@]}"
run cotrain_shared "${MIX[@]}"
run cotrain_independent "${MIX[@]}" --policy.noise_levels=independent
run robot_only_independent "${ROBOT[@]}" --policy.noise_levels=independent
echo "$(date +%T) all trained"
