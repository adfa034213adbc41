# Issue 25's proof on a world no one here wrote: the shipped tiny autoencoder fine-tuned on Bullet's renders
# (python tools/bullet_world.py --out data/bullet; the official layout: datasets/, data_splits/, config/).
# The shipped one reconstructs these frames at 22.7 dB (35.0 on the embedded world), so it is fine-tuned here.
#   nwm train autoencoder configs/bullet_autoencoder.yaml          (resumable; `make bullet` runs every step)
run_name: bullet-ae
results_dir: runs
from_checkpoint: checkpoints/embedded-ti/autoencoder.pt
data:
  root: data/bullet/datasets/bullet
  splits: data/bullet/data_splits/bullet
  data_config: data/bullet/config/data_config.yaml
  dataset_name: bullet
  image_size: 64
model:
  channels: [32, 64, 128]
  latent_channels: 4
train:
  batch_size: 32
  lr: 5.0e-4           # a fine-tune: half the from-scratch rate of configs/custom_autoencoder.yaml
  lr_schedule: cosine
  warmup: 50
  total_steps: 600
  ema_decay: 0.999
  ema_warmup: true
  bf16: auto
  threads: 1
  log_every: 50
  val_every: 200
  ckpt_every: 100
  seed: 0
