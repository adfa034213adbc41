# The goal distance of the embedded world: a learned planning energy that reads how far the goal stands
# from an imagined view (nwm/models/goal_distance.py). It reads the shipped autoencoder's latents.
run_name: embedded-goal-distance
results_dir: runs
autoencoder: checkpoints/embedded-ti/autoencoder.pt
data:
  root: data/embedded
  train_split: data/embedded/splits/train
  test_split: data/embedded/splits/test
  data_config: data/embedded/data_config.yaml
  image_size: 64
pairs:
  train: 60000
  test: 4000
  goal_offset: 8
  radius: 2.5
  yaw_std: 0.8
  on_trajectory: 0.3
  clearance: 0.15
  extra_maps: 200     # maps made for the pairs only (train seeds 30,000-30,199): 24 maps alone over-fit
  extra_map_seed: 3
  extra_share: 0.7
model:
  width: 64
  hidden: 256
train:
  batch_size: 256
  lr: 1.0e-3
  lr_schedule: cosine
  warmup: 100
  total_steps: 2500
  weight_decay: 1.0e-2
  ema_decay: 0.999
  ema_warmup: true
  latent_noise: 0.1
  bf16: auto
  threads: 1
  log_every: 50
  val_every: 250
  ckpt_every: 250
  seed: 0
