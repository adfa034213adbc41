# The embedded world's CDiT: CDiT-Ti/2 (d 192, depth 6) on 4x16x16 latents, 64 tokens per frame.
# Departures from the official recipe, each a named option (official values in comments):
#   diffusion.predict_v: true          (official: epsilon prediction)
#   data.min_offset/max_offset: 1..8   (official: -64..64 frames)
#   train.lr 3e-4, cosine schedule     (official: 8e-5 constant)
#   train.ema_decay 0.9995             (official: 0.9999, too slow for a 20k-step run)
run_name: embedded-wm
results_dir: runs
autoencoder: runs/embedded-ae/checkpoints/latest.pt
data:
  root: data/embedded
  train_split: data/embedded/splits/train
  test_split: data/embedded/splits/test
  data_config: data/embedded/data_config.yaml
  image_size: 64
  context_size: 4
  goals_per_obs: 4
  min_offset: 1
  max_offset: 8
  len_traj_pred: 8
  pinned_offset: null  # official: absent; 8 pins every window's first goal at the planners' horizon (not shipped)
model:
  name: CDiT-Ti/2
  latent_size: 16
  latent_channels: 4
  context_noise_embedding: false  # official: absent; true embeds each context frame's noise std (train.context_noise)
  rollout_context_noise: 0.0      # with it: the std a rollout adds to the frames it feeds back (WorldModel.rollout)
diffusion:
  predict_v: true
train:
  batch_size: 8        # context windows per step; x goals_per_obs = 32 denoising examples
  lr: 3.0e-4
  lr_schedule: cosine
  warmup: 500
  total_steps: 16000   # ~0.6-1 s per step on one busy core: resumable across sessions
  stop_at: null        # an absolute step to stop at before total_steps (the schedule still runs to total)
  weight_decay: 0.0
  grad_clip: 10.0
  ema_decay: 0.9995
  ema_warmup: true     # official: constant decay from step 0
  context_noise: 0.0   # official 0: clean context; > 0 noises each context frame (std ~ U(0, value)) in training
  own_context: 0.0    # official 0: true context; p > 0 ends a step's windows in the model's own rollout with p
  own_context_frames: 4  # ... of 1..this many frames (EMA model, default sampler, latent feedback)
  bf16: auto           # bf16 autocast only where this machine runs it faster than fp32 (nwm.precision)
  threads: 1
  use_actions: true
  log_every: 50
  val_every: 500
  ckpt_every: 250
  keep_every: 5000
  sample_every: 1000
  seed: 0
