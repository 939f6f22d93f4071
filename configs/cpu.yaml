# Laptop-CPU preset: 64x64 RGB-D, a small CNN; the recipe chosen by measurement on the
# diagnostic ladder (docs/results/ladder/README.md, `python benchmarks/ladder.py`):
# - 2 observation steps (state and image), not 8: with an 8-step state history the policy
#   replays the motion in it and ignores its images (the "copycat" failure);
# - random 56 px crops of the 64 px frames in training (centre crop at test), RGB and depth alike;
# - an auxiliary loss from the demonstrations alone (policy.aux_demo_weight): the image features
#   must predict the commanded tool point at the next gripper event, i.e. the grasp point before
#   a grasp and the place point after it (policy.aux_demo_target: next_event; also end, ahead<N>:
#   anyview.data.demo_targets), in the camera frame for DP, in the robot base frame for pm_dp.
#   Every store has that label, real recordings and LeRobot imports too; off, with a note, for
#   policies without the head (bct, act). pm_dp from free views, 300 episodes through export and
#   import (docs/results/labels), development seeds: pick_cube 6% without any head, next_event
#   94%, end 96%; arrange_bottle next_event 56%, end 10% (its end pose names no bottle). Test
#   seeds 200000+, next_event: pick_cube 92%, arrange_bottle 72%, push_stick 100%; arrange_bottle
#   trained for 90 epochs (`--preset cpu_fast --epochs 90`; 6,400 steps are 27 of its epochs) 88%.
# - the simulator-only object head (policy.aux_object_weight: the objects' true positions from
#   data/object_state) is off: no real dataset has that label. It took one fixed camera's DP
#   on pick_cube from 46% to 76% and pm_dp from 6% to 98% (docs/results/point_maps); a run that
#   turns it on records train_labels "sim_object_pose" in its eval_info.json.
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
  aux_demo_weight: 1.0
  aux_demo_target: next_event
  horizon: 8
  num_train_timesteps: 100
  num_inference_steps: 10
  sampler: ddim
