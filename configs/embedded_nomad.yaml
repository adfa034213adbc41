# The embedded world's NoMaD policy: the `tiny` preset (four stride-2 conv blocks per encoder, d 128,
# 2 transformer layers, 64x64 frames, context 3 + current, 8 waypoints, DDPM K = 10).
# Train: nwm train policy configs/embedded_nomad.yaml [--max-steps N]  (resumable)
# Departures from the official recipe (docs/reference.md, NoMaD training), each a named option:
#   train.lr 3e-4, cosine schedule with 200 warm-up steps  (official: 1e-4, cosine per epoch, 4 warm-up epochs)
#   train.batch_size 32                                    (official: 256)
run_name: embedded-nomad
results_dir: runs
data:
  root: data/embedded
  train_split: data/embedded/splits/train
  test_split: data/embedded/splits/test
  data_config: data/embedded/data_config.yaml
  image_size: 64
model:
  preset: tiny          # any PRESETS["tiny"] setting may be overridden here
train:
  batch_size: 32
  lr: 3.0e-4
  lr_schedule: cosine
  warmup: 200
  total_steps: 4000
  weight_decay: 0.01    # the AdamW default, as the official code leaves it
  grad_clip: 10.0
  goal_mask_prob: 0.5
  alpha: 1.0e-4         # weight of the distance loss
  ema_power: 0.75       # diffusers EMAModel(power=0.75), as NoMaD
  ema_decay: 0.9999     # the cap of that warm-up (EMAModel max_value)
  threads: 1
  log_every: 50
  val_every: 500
  ckpt_every: 250
  seed: 0
