# Fine-tune the tiny autoencoder's decoder on the shipped world model's rollouts (nwm/train/decoder.py).
# The encoder is frozen: the world model's latent space, and the world model, stay as they are.
# A departure from the official recipe (which decodes with the autoencoder as trained), named and measured in
# docs/results/decoder_fine_tune.json (train.prediction_weight = train.cycle_weight = 0: more reconstruction training only).
run_name: embedded-decoder
results_dir: runs
from_checkpoint: runs/embedded-ae/checkpoints/latest.pt      # the autoencoder the world model was trained with
world_model: runs/embedded-wm-cont3/checkpoints/latest.pt    # whose rollouts it learns to decode
data:
  root: data/embedded
  train_split: data/embedded/splits/train
  test_split: data/embedded/splits/test
  data_config: data/embedded/data_config.yaml
  image_size: 64
predictions:           # rollouts along true paths, as nwm eval's (16 steps at 4 fps, default sampler)
  n_rollouts: 1200     # windows of the training maps, each rolled out with every feedback mode: 38,400 frames
  n_val_rollouts: 64   # of the test split's maps, for the log's test_prediction_psnr
  steps: 16
  fps: 4
  feedback: [decode, latent]
  batch_size: 32
  precision: auto
  seed: 1
train:
  batch_size: 32       # true frames, and as many predicted ones
  lr: 1.0e-4
  lr_schedule: cosine
  warmup: 50
  total_steps: 1000
  prediction_weight: 0.0   # decoded prediction vs the true frame (measured, not shipped: it trades one-shot PSNR for late-rollout PSNR)
  cycle_weight: 1.0        # re-encoded decoded prediction vs the prediction
  ema_decay: 0.99
  bf16: auto           # bf16 autocast only where this machine runs it faster than fp32 (nwm.precision)
  threads: 1
  log_every: 50
  val_every: 250
  ckpt_every: 250
  seed: 0
