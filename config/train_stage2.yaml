# Stage 2 of the shipped offroad model (models/bevrender_offroad.pt): starts from stage 1's
# best weights (config/train.yaml, L1 on the last frame, 1500 steps) and trains with every
# frame's render supervised and a gray-NCC term that the L1 loss lacks (stage 1's renders
# stayed near the mean colour: val L1 0.049 = a constant mean-colour render). Four more worlds.
# Reproduce both stages, the export, the evaluation and the card: `make model`, or by hand:
#   torchrun --standalone --nproc-per-node 2 -m bevrender_ros.training.train \
#       --config config/train.yaml --no-progress
#   torchrun --standalone --nproc-per-node 2 -m bevrender_ros.training.train \
#       --config config/train_stage2.yaml --no-progress
# Keys and defaults: bevrender_ros/training/config.py. Override with --set key=value.
seed: 1
run_dir: checkpoints/offroad-stage2
data:
  worlds_dir: .cache/worlds
  # Training worlds: simulator seeds 101-106, 108-111 (seeds 1-20 are reserved for evaluation).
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
  init_from: checkpoints/offroad/best.pt
  batch_size: 4            # per rank (x 6 supervised renders)
  max_steps: 2000
  max_minutes: 150.0        # safety cap per process start
  lr: 1.0e-3
  min_lr: 2.0e-5
  weight_decay: 0.05
  warmup_steps: 50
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
