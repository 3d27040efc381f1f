"""Instance masks from one image: the segmenters (``maskrcnn``: torchvision's Mask R-CNN with weights the user
brings; ``trained``: the project's own; ``files``: masks a user drew) and their evaluation (``evaluate``: mask AP).

Backends are built by name through :mod:`monodiff9d.perception.registry`; this package imports nothing heavy."""
