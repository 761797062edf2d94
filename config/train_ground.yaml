# Fine-tune of the shipped offroad model with the ground skip path (issue 16): the current views
# projected onto the ground at full render resolution refine the render
# (bevrender_ros/model/ground.py, BevRenderConfig.ground_width), so that the network can carry
# the texture its cameras see into the BEV instead of the look of its training terrain. The
# path starts at zero: step 0 renders exactly what the shipped model renders.
# Run once (2026-12-16, 41 min on 2 cores): worse than the shipped model on both validation
# worlds, so not adopted; the measurements are in bevrender_ros/model/README.md.
# World mix (a subset of config/train_varied.yaml, all disjoint from every held-out world):
#   - offroad-varied seeds 201-206 (a random map style per seed: bevrender_ros/sim/styles.py);
#   - the corpus orthophoto yell-541000-4977000 (role train in data/orthophotos/SOURCES.yaml),
#     seeds 301-304, with its trees and bushes in 3D;
#   - offroad seeds 101-102 (the shipped model's own training worlds: keep their look).
# Validation (checkpoint selection): offroad 107 and offroad-varied 130. Held-out results:
# offroad seeds 1-10 and the held-out orthophoto's worlds, never used here.
#   torchrun --standalone --nproc-per-node 2 -m bevrender_ros.training.train \
#       --config config/train_ground.yaml --no-progress
# Keys and defaults: bevrender_ros/training/config.py. Override with --set key=value.
seed: 17
run_dir: checkpoints/offroad-ground
data:
  worlds_dir: .cache/worlds
  orthophotos_dir: .cache/orthophotos
  worlds:
    - {preset: offroad-varied, seed: 201, frames: 450}
    - {preset: offroad-varied, seed: 202, frames: 450}
    - {preset: offroad-varied, seed: 203, frames: 450}
    - {preset: offroad-varied, seed: 204, frames: 450}
    - {preset: offroad-varied, seed: 205, frames: 450}
    - {preset: offroad-varied, seed: 206, frames: 450}
    - {map_image: yell-541000-4977000, seed: 301, frames: 300}
    - {map_image: yell-541000-4977000, seed: 302, frames: 300}
    - {map_image: yell-541000-4977000, seed: 303, frames: 300}
    - {map_image: yell-541000-4977000, seed: 304, frames: 300}
    - {preset: offroad, seed: 101, frames: 450}
    - {preset: offroad, seed: 102, frames: 450}
  val_worlds:
    - {preset: offroad, seed: 107, frames: 300}
    - {preset: offroad-varied, seed: 130, frames: 300}
  cache_dir: .cache/datasets
sample:
  history: 5
  window_s: 5.0
  history_mode: mixed
  recent_prob: 0.5
  motion_source: truth
  supervise: all
model:
  attention: local
  cell_size_m: 1.832
  ground_width: 8          # the ground skip path (0: none, the shipped model)
train:
  init_from: models/bevrender_offroad.pt   # the shipped model (exported weights)
  batch_size: 4            # per rank (x 6 supervised renders)
  max_steps: 300
  max_minutes: 100.0       # safety cap per process start; resume continues the run
  lr: 4.0e-4
  min_lr: 2.0e-5
  weight_decay: 0.05
  warmup_steps: 30
  schedule: cosine
  grad_clip: 1.0
  loss: l1
  ncc_weight: 0.2
  threads: 2
  checkpoint_minutes: 4.0
  log_every: 10
val:
  every_minutes: 12.0
  loss_samples: 48
  max_frames: 150
  match_every: 2
  search_m: 100.0
