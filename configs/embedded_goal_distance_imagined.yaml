# The goal distance trained on the pairs a planner meets: the shipped world model's imagined last frames of
# NoMaD's candidates (and of perturbations of them) toward explored goals on 200 maps it never saw, beside the
# goal's true view (nwm/train/imagined_pairs.py). Batches are whole pools, with a ranking loss within each.
run_name: embedded-goal-distance-imagined
results_dir: runs
autoencoder: checkpoints/embedded-ti/autoencoder.pt
world_model: embedded-ti
data:
  root: data/embedded           # its render settings; the pools are drawn on maps made for them
  train_split: data/embedded/splits/train
  test_split: data/embedded/splits/test
  data_config: data/embedded/data_config.yaml
  image_size: 64
imagined:
  examples: 1600                # pools of 32: 51,200 pairs (about 40 min on one core)
  test_examples: 100            # held-out pools, on maps of seed block 4
  pool: 32
  perturbed_share: 0.5
  draws: 4
  maps: 200                     # train seeds 30,000-30,199 (block 3)
  map_seed: 3
  test_map_seed: 4
  goal_offset: 8
model:
  width: 64
  hidden: 256
train:
  batch_size: 512               # 16 whole pools
  lr: 1.0e-3
  lr_schedule: cosine
  warmup: 100
  total_steps: 1500
  weight_decay: 1.0e-2
  ema_decay: 0.999
  ema_warmup: true
  latent_noise: 0.0             # the candidates are imagined already
  rank_weight: 1.0
  rank_margin: 0.1
  bf16: auto
  threads: 1
  log_every: 50
  val_every: 250
  ckpt_every: 250
  seed: 0
