# A compact model that trains on a CPU in minutes, on the project's own synthetic scenes:
#   monodiff9d synth --out data/synth --scenes 20 --split train
#   monodiff9d synth --out data/synth --scenes 2 --split val --seed 1
#   monodiff9d train --config configs/compact.yaml
model: {preset: compact}
diffusion: {preset: paper}
data:
  synthetic_root: data/synth
  synthetic_dataset: synthetic
  real_dataset: null                # no real source
  batch_sizes: [32]
  depth: sensor
  augment: official
  num_workers: 2
  val_root: data/synth
  val_dataset: synthetic
  val_split: val
  val_frames: 20
optim:
  lr_min: 1.0e-5
  lr_max: 1.0e-3
  step_size: 500
  grad_clip_norm: 1.0
out_dir: runs/compact
max_steps: 2000
log_every: 20
val_every: 500
ckpt_every: 500
seed: 0
