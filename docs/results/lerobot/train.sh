#!/usr/bin/env bash
# LeRobot 0.4.4's diffusion policy on the exported 300-episode free-view pick_cube store (issue 37).
# First: anyview export outputs/labels/pick_cube_default_300.sim.zarr --format lerobot --out outputs/lerobot_cmp/pick_cube_300_lerobot --repo-id anyview/pick_cube_300
# cpu scale: the UNet widths, crop, learning rate and warmup of anyview's cpu preset; ResNet-18
# from scratch (no ImageNet weights offline), DDIM 10 steps at inference.
set -euo pipefail
mkdir -p "$(dirname "$0")/../../../outputs/lerobot_cmp"
cd "$(dirname "$0")/../../../outputs/lerobot_cmp"  # run from anywhere; outputs are gitignored
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 HF_LEROBOT_HOME=$PWD/hf_home WANDB_MODE=disabled MUJOCO_GL=egl
LR=../../.venv-lerobot/bin
if [ -d diffusion/checkpoints/last ]; then
  exec $LR/lerobot-train --config_path=diffusion/checkpoints/last/pretrained_model/train_config.json --resume=true
fi
exec $LR/lerobot-train --dataset.repo_id=anyview/pick_cube_300 --dataset.root=$PWD/pick_cube_300_lerobot \
  --dataset.video_backend=pyav --policy.type=diffusion --policy.device=cpu --policy.push_to_hub=false \
  --policy.pretrained_backbone_weights=null --policy.down_dims='[64,128,256]' --policy.diffusion_step_embed_dim=64 \
  --policy.crop_shape='[56,56]' --policy.noise_scheduler_type=DDIM --policy.num_inference_steps=10 \
  --policy.optimizer_lr=5e-4 --policy.scheduler_warmup_steps=50 \
  --batch_size=64 --steps=2000 --save_freq=250 --log_freq=50 --eval_freq=0 --num_workers=1 --seed=1000 \
  --wandb.enable=false --output_dir=$PWD/diffusion
