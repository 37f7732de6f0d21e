set -uo pipefail
export PYTHONPATH=/work/cfg-src MUJOCO_GL=egl HF_HUB_OFFLINE=1 WANDB_MODE=disabled OMP_NUM_THREADS=1 TOKENIZERS_PARALLELISM=false
B=/work/main/.venv/bin
CFG=/work/cfg-src/lerobot_pad/configs/pad_metaworld_cpu.json
ROBOT=(--dataset.repo_id=local/fair_tuning --dataset.root=/work/exp/fair/data/tuning "--dataset.episodes=[0,1,2,20,21,22,40,41,42]")
COMMON=(--config_path=$CFG --batch_size=32 --num_workers=1 --seed=1 --steps=100000000 --log_freq=100
        --policy.device=cpu --policy.push_to_hub=false --checkpoint_cpu_minutes=5,10)
name=robot_only_text_dropout
if ! grep -q '"mark_minutes": 10' train/$name/cpu_time.json 2>/dev/null; then
  rm -rf train/$name; echo "$(date +%T) train $name"
  $B/lerobot-pad-train "${COMMON[@]}" "${ROBOT[@]}" --policy.text_dropout=0.1 --output_dir=train/$name > logs/$name.log 2>&1 || echo "FAILED $name"
fi
echo "$(date +%T) done"
