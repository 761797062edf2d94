# Stage 1 of the shipped offroad model (models/bevrender_offroad.pt; stage 2:
# config/train_stage2.yaml starts from this run's best.pt). All of it: `make model`.
# Stage 1 alone (2 CPU processes, gloo; the worlds are generated when missing):
#   torchrun --standalone --nproc-per-node 2 -m bevrender_ros.training.train \
#       --config config/train.yaml --no-progress
# Single process: bevrender train --config config/train.yaml (global batch 4 instead of 8).
# Keys and defaults: bevrender_ros/training/config.py. Override with --set key=value.
seed: 0
run_dir: checkpoints/offroad
data:
  worlds_dir: .cache/worlds
  # Training worlds: simulator seeds 101-106 (seeds 1-20 are reserved for evaluation).
  worlds:
    - {preset: offroad, seed: 101, frames: 450}
    - {preset: offroad, seed: 102, frames: 450}
    - {preset: offroad, seed: 103, frames: 450}
    - {preset: offroad, seed: 104, frames: 450}
    - {preset: offroad, seed: 105, frames: 450}
    - {preset: offroad, seed: 106, frames: 450}
  # Held out as a whole sequence (its own map, appearance and trajectory).
  val_worlds:
    - {preset: offroad, seed: 107, frames: 300}
  cache_dir: .cache/datasets
sample:
  history: 5
  window_s: 5.0
  history_mode: mixed      # half paper (5 random in 5 s), half node cadence (last 5 frames)
  recent_prob: 0.5
  motion_source: truth     # ground-truth relative motions, as the paper trains
model:
  attention: local         # measured: see models/bevrender_offroad.md
  cell_size_m: 1.832       # 28 cells x 1.832 m = 51.3 m grid, the render's extent
train:
  batch_size: 4            # per rank
  max_steps: 1500
  max_minutes: 78.0        # safety cap of the CPU budget (the cosine is over max_steps)
  lr: 1.5e-3               # measured: 4e-5 (paper) is far too slow for a CPU-hour run
  min_lr: 2.0e-5
  weight_decay: 0.05
  warmup_steps: 50
  schedule: cosine
  grad_clip: 1.0
  loss: l1
  threads: 2               # in total: 1 per rank with 2 ranks
  checkpoint_minutes: 4.0
  log_every: 10
val:
  every_minutes: 12.0
  loss_samples: 48
  max_frames: 150
  match_every: 2
  search_m: 100.0
