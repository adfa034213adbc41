# Issue 25's proof: the shipped CDiT-Ti/2 (configs/embedded_world_model.yaml's recipe) fine-tuned on Bullet's
# renders, on the latents of configs/bullet_autoencoder.yaml, at the shipped fine-tunes' rate (lr 1e-4).
#   nwm train world-model configs/bullet_world_model.yaml          (resumable; `make bullet` runs every step)
run_name: bullet-wm
results_dir: runs
autoencoder: runs/bullet-ae/checkpoints/latest.pt
from_checkpoint: checkpoints/embedded-ti/world_model.pt
data:
  root: data/bullet/datasets/bullet
  splits: data/bullet/data_splits/bullet
  data_config: data/bullet/config/data_config.yaml
  dataset_name: bullet
  image_size: 64
  context_size: 4
  goals_per_obs: 4
  min_offset: 1
  max_offset: 8
  len_traj_pred: 8
model:
  name: CDiT-Ti/2
  latent_size: 16
  latent_channels: 4
diffusion:
  predict_v: true
train:
  batch_size: 8        # context windows per step; x goals_per_obs = 32 denoising examples
  lr: 1.0e-4
  lr_schedule: cosine
  warmup: 200
  total_steps: 3000    # ~1-1.5 s per step on one busy core: about an hour
  ema_decay: 0.9995
  ema_warmup: true
  bf16: auto
  threads: 1
  log_every: 50
  val_every: 500
  ckpt_every: 250
  sample_every: 1000
  seed: 0
