"""Training the three networks: :mod:`~monodiff9d.training.pose` (the pose network), :mod:`~monodiff9d.training.depth`
(the depth network) and :mod:`~monodiff9d.training.segmenter` (the segmenter), with the configs, LR schedules,
checkpoints, signals and distributed helpers they use."""
