# The embedded default: the compact network (10.8M parameters) on the project's own synthetic scenes,
# the recipe measured by benchmarks/learning.py (docs/benchmarks.md, "Learning curves"): 600 steps of
# batch 32, one LR triangle 1e-5 -> 1e-3 -> 1e-5, x0 prediction. 0.38-0.66 s per step measured on a 2-core
# CPU (4-7 minutes; cpu_amp: true, bfloat16, 0.33 s); held-out val there: 3D50 95 %, 10°10cm 41 %, median
# 4.9° / 0.7 cm (the regression twin: 62 %, 30 %, 7.3°; the paper's epsilon objective: 0 %, 0-4 %, 43-53°).
# 3000 steps did not do better on val (39 %): the model memorises its training instances.
# RGB backbone tiny_cnn (the preset's): the ImageNet EfficientNet-Lite0 start learns faster per step (3D50 60 % at
# step 150 against 16 %) but its step costs 6-8x as much here, so within this CPU budget tiny_cnn is far ahead.
#   monodiff9d synth --out data/synth --scenes 40 --frames 5 --split train --seed 100 --workers 2
#   monodiff9d synth --out data/synth --scenes 8 --frames 5 --split val --seed 101 --workers 2
#   monodiff9d train --config configs/compact.yaml
model: {preset: compact}
diffusion: {preset: x0}             # the paper's schedule and DDIM [500, 0]; the network predicts x0
data:
  synthetic_root: data/synth
  synthetic_dataset: synthetic
  real_dataset: null                # no real source
  batch_sizes: [32]
  depth: sensor
  augment: official
  num_workers: 1                    # cached frames: 6.6 ms a sample, 0.21 CPU-s a batch (measured)
  val_root: data/synth
  val_dataset: synthetic
  val_split: val
  val_frames: 40
optim:
  lr_min: 1.0e-5
  lr_max: 1.0e-3
  step_size: 300
  grad_clip_norm: 1.0
out_dir: runs/compact
max_steps: 600
log_every: 20
val_every: 150
ckpt_every: 150
seed: 0
