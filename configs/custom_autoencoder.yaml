# The tiny autoencoder for YOUR dataset, in the official repository's layout (docs/your-data.md).
# Fill in the four data lines (paths are relative to where you run `nwm`, or absolute), then:
#   nwm data check datasets/mybot --splits data_splits/mybot --data-config config/data_config.yaml --dataset mybot
#   nwm train autoencoder configs/custom_autoencoder.yaml [--max-steps N]   (resumable)
# 64x64 frames -> 4x16x16 latents; frames are centre-cropped to 4:3, then squashed to a square (the official
# transform; a data config section with image_transform: resize only squashes).
# A fine-tune of the shipped autoencoder (the Bullet proof's recipe, configs/bullet_autoencoder.yaml: 600 steps).
# From scratch instead: drop from_checkpoint, lr 1.0e-3, warmup 100, total_steps 1500 (40-50 min here).
run_name: mybot-ae
results_dir: runs
from_checkpoint: shipped:embedded-ti/autoencoder
data:
  root: datasets/mybot                  # FILL IN: the folder of <traj>/0.jpg ... and <traj>/traj_data.pkl
  splits: data_splits/mybot             # FILL IN: the folder holding train/ and test/ traj_names.txt
  data_config: config/data_config.yaml  # FILL IN: the official config/data_config.yaml (or your own)
  dataset_name: mybot                   # FILL IN: your dataset's section in it (recon, scand, sacson, ...)
  image_size: 64
model:
  channels: [32, 64, 128]
  latent_channels: 4
train:
  batch_size: 32
  lr: 5.0e-4          # a fine-tune: half the from-scratch rate
  lr_schedule: cosine
  warmup: 50
  total_steps: 600
  ema_decay: 0.999
  ema_warmup: true  # (1+s)/(10+s) ramp: a short run must not keep its first weights in its average
  bf16: auto        # bf16 autocast only where this machine runs it faster than fp32 (nwm.precision)
  threads: 1
  log_every: 50
  val_every: 200
  ckpt_every: 100
  seed: 0
