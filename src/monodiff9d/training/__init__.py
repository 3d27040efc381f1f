"""Training the three networks through one harness.

* :mod:`~monodiff9d.training.loop`: the harness every run goes through (:class:`~monodiff9d.training.loop.Trainer`:
  the step loop, logs, checkpoints, exact resume, SIGINT / SIGTERM, DDP, the device check) and the
  :class:`~monodiff9d.training.loop.TrainingTask` protocol a network implements;
* :mod:`~monodiff9d.training.pose`, :mod:`~monodiff9d.training.depth`, :mod:`~monodiff9d.training.segmenter`: what
  each network brings (its config, data, loss, evaluation and weights file); :mod:`~monodiff9d.training.frames`: what
  the depth and segmenter runs share (their frames);
* :mod:`~monodiff9d.training.config`: the config base all three configs share; :mod:`~monodiff9d.training.lr`: the
  LR schedules; :mod:`~monodiff9d.training.checkpoint`, :mod:`~monodiff9d.training.distributed`,
  :mod:`~monodiff9d.training.interrupt`, :mod:`~monodiff9d.training.validate`: the pieces the harness is made of.

``Trainer(PoseTraining(PoseTrainConfig.load("configs/compact.yaml"))).fit()`` is what ``monodiff9d train`` runs.
"""
