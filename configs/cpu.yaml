# Laptop-CPU preset: 64x64 RGB-D, a small CNN; the recipe chosen by measurement on the
# diagnostic ladder (docs/results/ladder/README.md, `python benchmarks/ladder.py`):
# - 2 observation steps (state and image), not 8: with an 8-step state history the policy
#   replays the motion in it and ignores its images (the "copycat" failure);
# - random 56 px crops of the 64 px frames in training (centre crop at test), RGB and depth alike;
# - a sim-only auxiliary loss: the image features must predict the task objects' positions in the
#   camera frame (policy.aux_object_weight; every object, policy.aux_objects: all; off, with a
#   note, for stores without object poses and for policies without the head: bct, act). One fixed camera, pick_cube, 200 episodes, 6,400 steps:
#   46% without it, 76% with it (50 episodes each, same seeds). pm_dp's head predicts the object
#   in the robot base frame instead (policy.aux_object_frame: auto): from free views, 300
#   episodes, 6% without it, 98% with it (docs/results/point_maps).
# 90 epochs are 5,760 steps on 200 fixed-camera pick_cube episodes (64 steps per epoch); Cal. DP's stage 2
# gets 20 more epochs. Longer is better but not laptop-sized: epochs=200 (12,800 steps, 55 min on
# one thread) takes the fixed-camera rung from 76% to 92% (docs/results/ladder).
batch_size: 64
lr: 5.0e-4
epochs: 90          # stage 1
stage2_epochs: 20   # stage 2 (calibration policies)
warmup_steps: 50
checkpoint_every: 500
log_every: 20
threads: 2
policy:
  image_size: 64
  encoder: small_cnn
  encoder_dim: 128
  state_embed_dim: 64
  down_dims: [64, 128, 256]
  diffusion_step_embed_dim: 64
  n_obs: 2
  n_obs_images: 2
  crop: 56
  aux_object_weight: 1.0
  horizon: 8
  num_train_timesteps: 100
  num_inference_steps: 10
  sampler: ddim
