# The paper's recipe (MonoDiff9D, ICRA 2025) with the official network and diffusion settings.
# Data: CAMERA25 (synthetic) + REAL275 (real) in the NOCS layout, with DINOv2 ViT-L metric depth
# precomputed next to each image (<frame>_dinov2_depth.npy). Null roots are taken from $MONODIFF9D_DATA:
#   MONODIFF9D_DATA=/data/NOCS monodiff9d train --config configs/paper.yaml
# or set them: --set data.synthetic_root=/data/NOCS --set data.real_root=/data/NOCS --set data.val_root=/data/NOCS
model: {preset: paper}
diffusion: {preset: paper}          # linear betas, T=1000, DDIM 2 steps (leading), x0 clipping, official loss
data:
  synthetic_root: null
  synthetic_dataset: CAMERA
  synthetic_split: train
  real_root: null
  real_dataset: Real
  real_split: train
  batch_sizes: [24, 24]             # 24 synthetic + 24 real per batch
  depth: dinov2_depth.npy           # <frame>_dinov2_depth.npy, metres
  augment: official
  num_workers: 8
  val_root: null
  val_dataset: Real
  val_split: test
  val_frames: 200                   # a seeded, spread-out subset of REAL275 test
  val_masks: auto                   # REAL275 test: the NOCS Mask R-CNN masks (the published protocol)
optim:
  lr_min: 1.0e-6
  lr_max: 1.0e-4
  step_size: 20000                  # the paper; the official code uses 10000 with restart_every: 200000
  grad_clip_norm: null              # the official code does not clip
out_dir: runs/paper
max_steps: 2000000                  # the official run: 1000 epochs x 2000 iterations
log_every: 50
val_every: 20000
ckpt_every: 20000
seed: 1
amp: true
# The official code starts ResNet18 from ImageNet weights; bring torchvision's file (nothing is downloaded):
rgb_backbone_init: null             # e.g. ~/.cache/torch/hub/checkpoints/resnet18-f37072fd.pth
