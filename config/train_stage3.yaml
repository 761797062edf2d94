# Stage 3 of the shipped offroad model (models/bevrender_offroad.pt): continues from stage 2's
# best weights (config/train_stage2.yaml) on 16 worlds instead of 10. Stage 2's validation
# match peaked at step 1040 and then fell while the training loss kept falling: over-fitting
# to 10 maps, so this stage adds six new worlds (seeds 112-117) at a lower learning rate.
# Reproduce all stages, the export, the evaluation and the card: `make model`, or by hand:
#   torchrun --standalone --nproc-per-node 2 -m bevrender_ros.training.train \
#       --config config/train_stage3.yaml --no-progress
# Keys and defaults: bevrender_ros/training/config.py. Override with --set key=value.
seed: 3
run_dir: checkpoints/offroad-stage3
data:
  worlds_dir: .cache/worlds
  # Training worlds: simulator seeds 101-106, 108-117 (seeds 1-20 are reserved for evaluation).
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
  init_from: checkpoints/offroad-stage2/best.pt
  batch_size: 4            # per rank (x 6 supervised renders)
  max_steps: 1000
  max_minutes: 100.0       # safety cap per process start
  lr: 5.0e-4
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
