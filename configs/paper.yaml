# The paper's setting (section 5, appendix): 256x256 RGB-D, ResNet-18 (GroupNorm), batch 128,
# lr 5e-4, DDPM with 100 steps, 1,200 epochs of stage 1 and 200 of stage 2. GPU scale.
batch_size: 128
lr: 5.0e-4
epochs: 1200
stage2_epochs: 200
warmup_steps: 500
checkpoint_every: 5000
log_every: 50
policy:
  image_size: 256
  encoder: resnet18_gn
  crop: 232
  encoder_dim: 512
  state_embed_dim: 64
  down_dims: [256, 512, 1024]
  diffusion_step_embed_dim: 128
  n_obs: 8
  horizon: 8
  num_train_timesteps: 100
  num_inference_steps: 10
  sampler: ddim
