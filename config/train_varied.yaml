# Fine-tune of the shipped offroad model on varied procedural styles + a real orthophoto (issue
# 16: the network generalizes beyond its procedural worlds), sized for one 3-hour session on 2
# CPU cores: 20 worlds of 300 frames (simulated in about 35 min, ~1.5 min each) and 400 steps
# (about 25 min alone on the machine). World mix, all disjoint from every held-out world:
#   - offroad seeds 101-106 (the shipped model's own training worlds: keep their look);
#   - offroad-varied seeds 201-212 (a random map style per seed: palette, season, texture,
#     vegetation, trails, soil, water, relief; bevrender_ros/sim/styles.py);
#   - the corpus orthophoto yell-541000-4977000 (role train in data/orthophotos/SOURCES.yaml;
#     fetched with `bevrender orthophotos fetch` when missing), seeds 301-302, with its trees and
#     bushes in 3D. Held-out real map yell-528000-4978000 is refused by training.
# Validation (checkpoint selection): offroad 107 and offroad-varied 130 (validation seeds
# 130-139 are for new tuning). Held-out results: offroad seeds 1-10 and the held-out
# orthophoto's worlds (seeds 1-3), never used here.
#   torchrun --standalone --nproc-per-node 2 -m bevrender_ros.training.train \
#       --config config/train_varied.yaml --no-progress
# Keys and defaults: bevrender_ros/training/config.py. Override with --set key=value.
seed: 16
run_dir: checkpoints/offroad-varied
data:
  worlds_dir: .cache/worlds
  orthophotos_dir: .cache/orthophotos
  worlds:
    - {preset: offroad, seed: 101, frames: 300}
    - {preset: offroad, seed: 102, frames: 300}
    - {preset: offroad, seed: 103, frames: 300}
    - {preset: offroad, seed: 104, frames: 300}
    - {preset: offroad, seed: 105, frames: 300}
    - {preset: offroad, seed: 106, frames: 300}
    - {preset: offroad-varied, seed: 201, frames: 300}
    - {preset: offroad-varied, seed: 202, frames: 300}
    - {preset: offroad-varied, seed: 203, frames: 300}
    - {preset: offroad-varied, seed: 204, frames: 300}
    - {preset: offroad-varied, seed: 205, frames: 300}
    - {preset: offroad-varied, seed: 206, frames: 300}
    - {preset: offroad-varied, seed: 207, frames: 300}
    - {preset: offroad-varied, seed: 208, frames: 300}
    - {preset: offroad-varied, seed: 209, frames: 300}
    - {preset: offroad-varied, seed: 210, frames: 300}
    - {preset: offroad-varied, seed: 211, frames: 300}
    - {preset: offroad-varied, seed: 212, frames: 300}
    - {map_image: yell-541000-4977000, seed: 301, frames: 300}
    - {map_image: yell-541000-4977000, seed: 302, frames: 300}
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
train:
  init_from: models/bevrender_offroad.pt   # the shipped model (exported weights)
  batch_size: 4            # per rank (x 6 supervised renders)
  max_steps: 400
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
  every_minutes: 18.0
  loss_samples: 48
  max_frames: 150
  match_every: 2
  search_m: 100.0
