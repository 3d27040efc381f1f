# The synthetic-trained instance segmenter (perception backend `synthetic-trained`): torchvision's Mask R-CNN
# on an ImageNet EfficientNet-Lite0 + FPN, trained on the project's generated scenes only (nothing downloaded).
# Data: the release set (generator 2.0, sim-to-real randomisation), shared with configs/depth.yaml:
#   monodiff9d synth --out data/release --scenes 1000 --frames 4 --split train --seed 100 --workers 2
#   monodiff9d synth --out data/release --scenes 25 --frames 4 --split val --seed 101 --workers 2
#   monodiff9d train-segmenter --config configs/segmenter.yaml
# then: perception.segmenter("synthetic-trained", checkpoint="runs/segmenter/segmenter.pt").
# 4000 steps of batch 2 are two passes over the 4000 training frames. Time: one torch thread for the step and one
# loader process; see weights/README.md for the measured time of the release run.
net:
  backbone: efficientnet_lite0
  feature_stages: [2, 4, 6]         # FPN on strides 8, 16, 32 (+ a pooled stride-64 level)
  frozen_stages: 3                  # stem and stages 0-2 (strides 2-8) not trained; BatchNorm frozen everywhere
  fpn_channels: 96
  anchor_sizes: [[16, 24], [32, 48], [64, 96], [128, 224]]   # pixels of the resized image
  aspect_ratios: [0.5, 1.0, 2.0]
  min_size: 320                     # a 640 x 480 frame runs at 427 x 320
  max_size: 427
  box_head_dim: 256
  mask_head_layers: 4
  rpn_batch_size_per_image: 128
  box_batch_size_per_image: 128
  detections_per_image: 30
data_root: data/release
dataset: synthetic
split: train
val_dataset: synthetic
val_split: val
val_frames: 40
val_every: 500
batch_size: 2
num_workers: 1                      # decoding and augmentation on the second core
threads: 1                          # the training step on one core (two threads stall when the CPU is shared)
min_mask_pixels: 20
flip_probability: 0.5
color_jitter: 0.3
train_min_sizes: [256, 288, 320]    # short side drawn per batch (scale jitter; 320 at test time)
optimizer: sgd
lr: 0.01
momentum: 0.9
weight_decay: 1.0e-4
warmup_steps: 100
lr_schedule: cosine
min_lr_factor: 0.01
grad_clip_norm: 10.0
backbone_init: imagenet
max_steps: 4000
log_every: 20
ckpt_every: 250
seed: 0
out_dir: runs/segmenter
