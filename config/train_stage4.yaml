# Stage 4, TRIED AND NOT SHIPPED (models/bevrender_offroad.md, Notes): continues from stage 3's
# last weights on 22 worlds (+ seeds 118-123) at a lower learning rate, 700 steps, 35.9 min.
# Validation loss 0.1581 -> 0.1561 and the validation run's match 89.3 -> 92.0 %, but with the
# node's matching on the validation world the single-frame match fell 77.3 -> 74.0 % (fused: 100
# % both), so stage 3 ships. Kept to reproduce that result:
#   torchrun --standalone --nproc-per-node 2 -m bevrender_ros.training.train \
#       --config config/train_stage4.yaml --no-progress
# Keys and defaults: bevrender_ros/training/config.py. Override with --set key=value.
seed: 4
run_dir: checkpoints/offroad-stage4
data:
  worlds_dir: .cache/worlds
  # Training worlds: simulator seeds 101-106, 108-123 (seeds 1-20 are reserved for evaluation).
  worlds:
    - {preset: offroad, seed: 101, frames: 450}
    - {preset: offroad, seed: 102, frames: 450}
    - {preset: offroad, seed: 103, frames: 450}
    - {preset: offroad, seed: 104, frames: 450}
    - {preset: offroad, seed: 105, frames: 450}
    - {preset: offroad, seed: 106, frames: 450}
    - {preset: offroad, seed: 108, frames: 450}
    - {preset: offroad, seed: 109, frames: 450}
    - {preset: offroad, seed: 110, frames: 450}
    - {preset: offroad, seed: 111, frames: 450}
    - {preset: offroad, seed: 112, frames: 450}
    - {preset: offroad, seed: 113, frames: 450}
    - {preset: offroad, seed: 114, frames: 450}
    - {preset: offroad, seed: 115, frames: 450}
    - {preset: offroad, seed: 116, frames: 450}
    - {preset: offroad, seed: 117, frames: 450}
    - {preset: offroad, seed: 118, frames: 450}
    - {preset: offroad, seed: 119, frames: 450}
    - {preset: offroad, seed: 120, frames: 450}
    - {preset: offroad, seed: 121, frames: 450}
    - {preset: offroad, seed: 122, frames: 450}
    - {preset: offroad, seed: 123, frames: 450}
  val_worlds:
    - {preset: offroad, seed: 107, frames: 300}
  cache_dir: .cache/datasets
sample:
  history: 5
  window_s: 5.0
  history_mode: mixed
  recent_prob: 0.5
  motion_source: truth
  supervise: all           # a render after every recurrent step is supervised (6 per window)
model:
  attention: local
  cell_size_m: 1.832
train:
  init_from: checkpoints/offroad-stage3/last.pt
  batch_size: 4            # per rank (x 6 supervised renders)
  max_steps: 700
  max_minutes: 60.0        # safety cap per process start
  lr: 3.0e-4
  min_lr: 2.0e-5
  weight_decay: 0.05
  warmup_steps: 30
  schedule: cosine
  grad_clip: 1.0
  loss: l1
  ncc_weight: 0.2          # + 0.2 x (1 - gray NCC): the matcher's score
  threads: 2
  checkpoint_minutes: 4.0
  log_every: 10
val:
  every_minutes: 12.0
  loss_samples: 48
  max_frames: 150
  match_every: 2
  search_m: 100.0
