# classifier-free guidance at evaluation: the text-dropout checkpoint at several guidance scales and steps
set -euo pipefail
export PYTHONPATH=/work/cfg-src
run=robot_only_text_dropout
ckpt=$(python3 -c "import json; rows=json.load(open('train/$run/cpu_time.json'))['checkpoints']; print([r['checkpoint'] for r in rows if r['mark_minutes']==10][0])")
for scale in 2.0 3.0; do
  copy=train/$run/guided_$scale
  rm -rf $copy && cp -r $ckpt/pretrained_model $copy
  python3 - "$copy/config.json" "$scale" <<'PY'
import json, sys
path, scale = sys.argv[1], float(sys.argv[2])
config = json.load(open(path)); config["guidance_scale"] = scale; json.dump(config, open(path, "w"), indent=2)
PY
done
TAG=+unguided bash eval.sh $run 10
TAG=+unguided_20steps bash eval.sh $run 10 --policy.num_inference_steps=20
for scale in 2.0 3.0; do
  /work/main/.venv/bin/lerobot-pad-evaluate-dataset --policy.path=train/$run/guided_$scale --dataset.root=/work/exp/few/test \
    --dataset.repo_id=local/few_test --max_frames 96 --modes --json figures/${run}_10+guided_$scale.json > figures/${run}_10+guided_$scale.txt 2>&1
  echo "$(date +%T) guided $scale"
done
