set -euo pipefail
export PYTHONPATH=/work/pilot-src MUJOCO_GL=egl HF_HUB_OFFLINE=1 WANDB_MODE=disabled OMP_NUM_THREADS=1
B=/work/main/.venv/bin
$B/lerobot-pad-collect-metaworld --tasks button-press-topdown-v3,drawer-close-v3,door-close-v3 --episodes_per_task 3 \
  --dataset.root /work/exp/few/test --dataset.repo_id local/few_test --image_size 96 --seed 777 --workers 0 --no_progress
$B/lerobot-pad-mix-datasets --robot /work/exp/fair/data/tuning=local/fair_tuning --robot_episodes_per_task 3 \
  --video /work/exp/fair/data/tuning=local/fair_tuning --video_skip_episodes_per_task 3 \
  --video /work/exp/fair/data/heldout=local/fair_heldout --video_skip_episodes_per_task 0 \
  --robot_fraction 0.7 --dataset.root /work/exp/few/mix --dataset.repo_id local/few_mix --no_progress
