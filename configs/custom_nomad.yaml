# The NoMaD policy for YOUR dataset, in the official repository's layout (docs/your-data.md): planning's proposals.
# Fill in the four data lines as in configs/custom_autoencoder.yaml, then:
#   nwm train policy configs/custom_nomad.yaml [--max-steps N]   (resumable)
# The `tiny` preset (64x64 frames, context 3 + current, 8 waypoints); departures from the official recipe as in
# configs/embedded_nomad.yaml (lr 3e-4 cosine, batch 32).
run_name: mybot-nomad
results_dir: runs
data:
  root: datasets/mybot                  # FILL IN: the folder of <traj>/0.jpg ... and <traj>/traj_data.pkl
  splits: data_splits/mybot             # FILL IN: the folder holding train/ and test/ traj_names.txt
  data_config: config/data_config.yaml  # FILL IN: the official config/data_config.yaml (or your own)
  dataset_name: mybot                   # FILL IN: your dataset's section in it (recon, scand, sacson, ...)
  image_size: 64                        # the preset's
model:
  preset: tiny
train:
  batch_size: 32
  lr: 3.0e-4
  lr_schedule: cosine
  warmup: 200
  total_steps: 4000
  weight_decay: 0.01
  grad_clip: 10.0
  goal_mask_prob: 0.5
  alpha: 1.0e-4
  ema_power: 0.75
  ema_decay: 0.9999
  threads: 1
  log_every: 50
  val_every: 500
  ckpt_every: 250
  seed: 0
