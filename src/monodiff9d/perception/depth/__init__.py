"""Depth from one image: the backends (``transformers``, ``trained``, ``simulated``), their evaluation against a
sensor depth (``evaluate``) and the batch job that writes a dataset's depth files (``precompute``).

Backends are built by name through :mod:`monodiff9d.perception.registry`; this package imports nothing heavy."""
