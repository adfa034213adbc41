# The tiny autoencoder of the embedded world: 64x64x3 frames -> 4x16x16 latents.
run_name: embedded-ae
results_dir: runs
data:
  root: data/embedded
  train_split: data/embedded/splits/train
  test_split: data/embedded/splits/test
  data_config: data/embedded/data_config.yaml
  image_size: 64
model:
  channels: [32, 64, 128]
  latent_channels: 4
train:
  batch_size: 32
  lr: 1.0e-3
  lr_schedule: cosine
  warmup: 100
  total_steps: 1500
  ema_decay: 0.999
  ema_warmup: true  # (1+s)/(10+s) ramp: a 1.5k-step run must not keep the random init in its average
  bf16: auto        # bf16 autocast only where this machine runs it faster than fp32 (nwm.precision)
  threads: 1
  log_every: 50
  val_every: 250
  ckpt_every: 250
  seed: 0
