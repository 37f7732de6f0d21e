# offline figures of one pilot checkpoint: eval.sh <run> <mark> [extra flags...]
set -euo pipefail
export PYTHONPATH=${PYTHONPATH:-/work/pilot-src} MUJOCO_GL=egl HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 TOKENIZERS_PARALLELISM=false
run=$1; mark=$2; shift 2
ckpt=$(python3 -c "import json,sys; rows=json.load(open('train/$run/cpu_time.json'))['checkpoints']; print([r['checkpoint'] for r in rows if r['mark_minutes']==$mark][0])")
tag=${TAG:-}
mkdir -p figures
/work/main/.venv/bin/lerobot-pad-evaluate-dataset --policy.path=$ckpt/pretrained_model --dataset.root=/work/exp/few/test \
  --dataset.repo_id=local/few_test --max_frames 96 --modes --json figures/${run}_${mark}${tag}.json "$@" > figures/${run}_${mark}${tag}.txt 2>&1
echo "$(date +%T) $run $mark$tag"
