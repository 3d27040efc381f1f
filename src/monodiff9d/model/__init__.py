"""The MonoDiff9D network: condition encoder and pose denoiser, built from a config dataclass.

* :mod:`~monodiff9d.model.config`: :class:`ModelConfig` (presets ``paper`` and ``compact``, ablations);
* :mod:`~monodiff9d.model.network`: :class:`MonoDiff9DNet` (``encode``, ``forward``, ``regress``);
* :mod:`~monodiff9d.model.pose`: the 15-d pose vector layout shared with the diffusion code;
* :mod:`~monodiff9d.model.official`: the authors' checkpoint (key mapping, loading, spec weights);
* :mod:`~monodiff9d.model.weights`: our weights file format.
"""
