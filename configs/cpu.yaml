# Laptop-CPU preset: 64x64 RGB-D, a small CNN, sized so both stages of Cal. DP on 100
# pick_cube episodes (~2,050 training windows: 32 steps per epoch) finish within an hour on
# 2 cores: 6,400 + 1,920 steps, ~22 min at the benchmarked 390 / 520 samples/s, ~50 min on a
# busy VM (2.4 steps/s measured; see docs/benchmarks.md).
batch_size: 64
lr: 5.0e-4
epochs: 200         # stage 1
stage2_epochs: 60   # stage 2 (calibration policies)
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
  n_obs: 8
  # Only the latest 2 of the 8 frames go through the CNN (the state MLP sees all 8), as
  # diffusion_policy's 2 observation steps: the CNN on all 8 frames alone costs ~220 ms of a
  # batch-64 step on 2 cores, more than the whole >= 300 samples/s budget (213 ms). The paper
  # preset keeps all 8 (n_obs_images unset).
  n_obs_images: 2
  horizon: 8
  num_train_timesteps: 100
  num_inference_steps: 10
  sampler: ddim
