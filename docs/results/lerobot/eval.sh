#!/usr/bin/env bash
# lerobot-eval of the LeRobot diffusion policy (train.sh) on anyview's free views and on the
# fixed camera, test seeds 200000-200049; anyview's pm_dp and DP (trained on the same 300
# episodes) on the fixed camera beside it. Each part is skipped once its eval_info.json exists.
set -euo pipefail
mkdir -p "$(dirname "$0")/../../../outputs/lerobot_cmp"
cd "$(dirname "$0")/../../../outputs/lerobot_cmp"  # run from anywhere; outputs are gitignored
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 HF_LEROBOT_HOME=$PWD/hf_home WANDB_MODE=disabled MUJOCO_GL=egl
LR=../../.venv-lerobot/bin
P=diffusion/checkpoints/last/pretrained_model
for space in default fixed; do
  [ -f eval_$space/eval_info.json ] || $LR/lerobot-eval --policy.path=$P --policy.device=cpu \
    --env.discover_packages_path=lerobot_env_anyview --env.type=anyview --env.task=pick_cube \
    --env.view_space=$space --env.image_size=64 --eval.n_episodes=50 --eval.batch_size=1 \
    --seed=200000 --output_dir=$PWD/eval_$space
done
AV=../../.venv/bin/anyview
for run in pm_dp-pick_cube-next_event dp-pick_cube-next_event; do
  [ -f ../labels/$run/eval_test_fixed/eval_info.json ] || $AV eval --checkpoint ../labels/$run --task pick_cube \
    --episodes 50 --seed 200000 --view-space fixed --workers 2 --videos 2 --out ../labels/$run/eval_test_fixed
done
