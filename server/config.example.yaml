# NWM Explorer server settings (nwm serve --config server/config.example.yaml). Flags override these.
host: 127.0.0.1          # anything but loopback needs `token`
port: 8000
# token: change-me-to-a-long-random-string
# shipped: embedded-ti   # a name from checkpoints/manifest.json (default: the manifest's default)
# checkpoint: path/to/world_model.pt
untrained: false
# Datasets for start frames and replays: a folder, or where the parts of the official layout lie.
# datasets:
#   embedded: data/embedded
#   mybot: {path: datasets/mybot, splits: data_splits/mybot, data_config: config/data_config.yaml, dataset: mybot}
torch_threads: 1         # 1: two threads ran 11-50x slower on a busy 2-core CPU
# compile_batches: [1, 16, 32]   # with --compile: graphs built after ready, in this order (default [1, 2, 4]; others run eager)
queue_size: 8            # waiting jobs; more -> 503 with Retry-After
job_timeout_s: 300
retry_after_s: 5
result_cache: 64
default_sampler: ddim
default_sampler_steps: 2   # DDIM 2, trailing for the shipped model: the frontier's choice (docs/results/frontier.json)
max_rollout_steps: 64
max_samples: 16
max_upload_bytes: 4194304
cors_origins: []         # closed by default
viser: true
# data_dir: runs/explorer   # sessions/, exports/, server.log
