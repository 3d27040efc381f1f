"""Depth from one image: the backends (``transformers``, ``trained``, ``simulated``), their evaluation against a
sensor depth (``evaluate``) and the batch job that writes a dataset's depth files (``precompute``).

The ``transformers`` backends rest on two helpers: ``hub`` finds a model's files offline (a local folder, or a hub
id in the Hugging Face cache that :func:`monodiff9d.environment.hf_hub_cache_dir` locates), and ``preprocess`` is
the torch re-implementation of the models' image processors, which also maps a prediction back onto the image's
pixels.

Backends are built by name through :mod:`monodiff9d.perception.registry`; this package imports nothing heavy."""
