# The CDiT world model for YOUR dataset, in the official repository's layout (docs/your-data.md), on the latents
# of configs/custom_autoencoder.yaml. Fill in the four data lines as there, then:
#   nwm train world-model configs/custom_world_model.yaml [--max-steps N]   (resumable)
# A fine-tune of the shipped CDiT-Ti/2 (the Bullet proof's recipe, configs/bullet_world_model.yaml: lr 1e-4, 3,000
# steps, about an hour here), whose recipe is the embedded world's (configs/embedded_world_model.yaml); its
# departures from the official one: predict_v, goals 1..8 frames ahead (official -64..64), a cosine schedule.
# From scratch instead: drop from_checkpoint, lr 3.0e-4, warmup 500, total_steps 16000 (8-9 h here).
run_name: mybot-wm
results_dir: runs
autoencoder: runs/mybot-ae/checkpoints/latest.pt   # the autoencoder run's checkpoint (its run_name)
from_checkpoint: shipped:embedded-ti/world_model
data:
  root: datasets/mybot                  # FILL IN: the folder of <traj>/0.jpg ... and <traj>/traj_data.pkl
  splits: data_splits/mybot             # FILL IN: the folder holding train/ and test/ traj_names.txt
  data_config: config/data_config.yaml  # FILL IN: the official config/data_config.yaml (or your own)
  dataset_name: mybot                   # FILL IN: your dataset's section in it (recon, scand, sacson, ...)
  image_size: 64                        # the autoencoder's
  context_size: 4
  goals_per_obs: 4
  min_offset: 1
  max_offset: 8                         # trajectories need context_size + len_traj_pred frames at least
  len_traj_pred: 8
model:
  name: CDiT-Ti/2
  latent_size: 16                       # image_size / 4
  latent_channels: 4
diffusion:
  predict_v: true
train:
  batch_size: 8        # context windows per step; x goals_per_obs = 32 denoising examples
  lr: 1.0e-4
  lr_schedule: cosine
  warmup: 200
  total_steps: 3000
  ema_decay: 0.9995
  ema_warmup: true
  bf16: auto
  threads: 1
  log_every: 50
  val_every: 500
  ckpt_every: 250
  keep_every: 5000
  sample_every: 1000
  seed: 0
