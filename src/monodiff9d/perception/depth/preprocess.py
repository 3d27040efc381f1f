"""The image preprocessing of the ``transformers`` depth models, re-implemented in torch, and the way back from a
prediction to the image's pixels.

:class:`Preprocessing` holds the values of a model's ``preprocessor_config.json`` and runs the steps of one of two
``transformers`` image processors on an ``(3, H, W) uint8`` image:

* ``style="dpt"``, the ``DPTImageProcessor`` (DINOv2 + DPT, Depth Anything): resize, rescale + normalise, centre
  zero padding;
* ``style="zoedepth"``, the ``ZoeDepthImageProcessor``: rescale, reflect padding, resize, normalise.

Each step also updates an :class:`Axis` per image axis, the affine map of the image's pixel centres into the
network input, and :func:`sample_back` uses the two to resample the network's prediction onto the image's pixels.

Why not call the ``transformers`` image processor itself:

* the estimator must know exactly where the image lies in the network input (resize, padding) to map the
  prediction back onto the image's pixels, which the processor does not report;
* the ``dpt-dinov2-*`` processor configs written by the conversion script carry the padding multiple as
  ``size_divisibility``, which the ``transformers`` 5 DPT processor does not read (it then fails on ``do_pad``
  with no ``size_divisor``);
* the steps run in torch on the estimator's device, and :func:`sample_back` on a whole batch.

The arithmetic is the processors' own (output sizes and their rounding, the antialiased uint8 resize of DPT, the
``align_corners`` float resize of ZoeDepth, the fused rescale + normalise);
``tests/perception/depth/test_depth_transformers.py`` compares the two on the same image. Used by
:mod:`monodiff9d.perception.depth.transformers`; imports torch, and torchvision when an image is processed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["Axis", "Preprocessing", "sample_back"]


@dataclass(frozen=True)
class Axis:
    """An affine map of pixel-centre coordinates along one image axis: ``out = a * in + b``."""

    a: float = 1.0
    b: float = 0.0

    def then(self, other: Axis) -> Axis:
        """This map followed by ``other``."""
        return Axis(other.a * self.a, other.a * self.b + other.b)


def _resize_axis(n: int, m: int, align_corners: bool = False) -> Axis:
    """Where a pixel centre goes when an axis of ``n`` pixels is resized to ``m``."""
    if align_corners:
        return Axis((m - 1) / (n - 1) if n > 1 else 1.0, 0.0)
    return Axis(m / n, 0.5 * m / n - 0.5)


def _center_pad(size: int, multiple: int) -> tuple[int, int]:
    """The (before, after) padding that brings ``size`` to a multiple of ``multiple``, centred like DINOv2's
    ``CenterPadding`` and the DPT processor's ``pad_image``."""
    pad = math.ceil(size / multiple) * multiple - size
    return pad // 2, pad - pad // 2


# PIL resample codes (what preprocessor_config.json stores) -> torchvision / torch interpolation mode names.
_RESAMPLE = {0: "nearest-exact", 2: "bilinear", 3: "bicubic"}


@dataclass(frozen=True)
class Preprocessing:
    """The steps of a ``DPTImageProcessor`` (``style="dpt"``: resize, rescale + normalise, centre zero padding)
    or a ``ZoeDepthImageProcessor`` (``style="zoedepth"``: rescale, reflect padding, resize, normalise), with the
    values of a ``preprocessor_config.json``. ``multiple`` is the network's patch size: an input that the steps
    leave at another size is centre-padded with zeros up to it (the network would otherwise drop the last
    pixels)."""

    style: str
    do_resize: bool
    height: int
    width: int
    keep_aspect_ratio: bool
    ensure_multiple_of: int
    resample: int
    do_rescale: bool
    rescale_factor: float
    do_normalize: bool
    image_mean: tuple[float, float, float]
    image_std: tuple[float, float, float]
    do_pad: bool
    size_divisor: int | None
    multiple: int

    @classmethod
    def from_config(
        cls, style: str, defaults: Mapping[str, Any], config: Mapping[str, Any], multiple: int, source: str
    ) -> Preprocessing:
        """``config`` (a parsed ``preprocessor_config.json``, possibly empty) over ``defaults``; ``source`` names
        the file in errors."""
        v = {**defaults, **{k: val for k, val in config.items() if val is not None}}
        # the dpt-dinov2 conversion script stores the padding multiple under the old name size_divisibility
        divisor = config.get("size_divisor") or config.get("size_divisibility") or defaults.get("size_divisor")
        size = v.get("size") or {}
        if not (isinstance(size, Mapping) and "height" in size and "width" in size):
            raise ValueError(f"{source}: 'size' should be {{'height': int, 'width': int}}, got {size!r}")
        multiple_of = v.get("ensure_multiple_of", 1)
        if not (float(multiple_of).is_integer() and multiple_of >= 1):
            raise ValueError(f"{source}: 'ensure_multiple_of' should be a positive integer, got {multiple_of!r}")
        resample = int(v.get("resample", 3))
        if resample not in _RESAMPLE or (style == "zoedepth" and resample == 0):
            raise ValueError(
                f"{source}: 'resample' {resample} is not supported; expected 2 (bilinear) or 3 (bicubic)"
                + (" or 0 (nearest)" if style == "dpt" else "")
            )
        mean, std = tuple(float(x) for x in v["image_mean"]), tuple(float(x) for x in v["image_std"])
        if len(mean) != 3 or len(std) != 3 or min(std) <= 0:
            raise ValueError(f"{source}: 'image_mean' / 'image_std' should be 3 values (std > 0), got {mean}, {std}")
        if v.get("do_pad") and style == "dpt" and not divisor:
            raise ValueError(f"{source}: 'do_pad' is true but there is no 'size_divisor' to pad to")
        return cls(
            style=style,
            do_resize=bool(v.get("do_resize", True)),
            height=int(size["height"]),
            width=int(size["width"]),
            keep_aspect_ratio=bool(v.get("keep_aspect_ratio", False)),
            ensure_multiple_of=int(multiple_of),
            resample=resample,
            do_rescale=bool(v.get("do_rescale", True)),
            rescale_factor=float(v.get("rescale_factor", 1 / 255)),
            do_normalize=bool(v.get("do_normalize", True)),
            image_mean=mean,
            image_std=std,
            do_pad=bool(v.get("do_pad", False)),
            size_divisor=int(divisor) if divisor else None,
            multiple=int(multiple),
        )

    def resized_size(self, h: int, w: int) -> tuple[int, int]:
        """The processors' ``get_resize_output_image_size``: to (height, width), with keep_aspect_ratio scaling
        both axes by the factor closer to 1, then each side rounded to a multiple of ensure_multiple_of (never
        below one multiple)."""
        sh, sw = self.height / h, self.width / w
        if self.keep_aspect_ratio:
            if abs(1 - sw) < abs(1 - sh):
                sh = sw
            else:
                sw = sh
        m = self.ensure_multiple_of
        # Python's round and numpy's both round half to even, as the two processors do
        return max(m, round(sh * h / m) * m), max(m, round(sw * w / m) * m)

    def input_size_text(self) -> str:
        """The network input size in words, for an estimator's metadata (``input_size``)."""
        if not self.do_resize:
            side = f"the image's own size, padded to a multiple of {self.size_divisor or self.multiple}"
            return side if self.style == "dpt" else "the image's own size"
        how = "keeping the aspect ratio (the side closer to its target)" if self.keep_aspect_ratio else "stretched"
        return f"resized to {self.height}x{self.width} {how}, sides multiples of {self.ensure_multiple_of}"

    def __call__(self, image: torch.Tensor) -> tuple[torch.Tensor, Axis, Axis]:
        """``(3, H, W) uint8`` -> the network input ``(3, h, w) float32`` and the maps of the image's pixel
        centres into it along y and x."""
        if self.style == "zoedepth":
            return self._zoedepth(image)
        return self._dpt(image)

    def _normalize(self, x: torch.Tensor, rescale: bool) -> torch.Tensor:
        from torchvision.transforms.v2 import functional as tvF

        mean = torch.tensor(self.image_mean, dtype=torch.float32, device=x.device)
        std = torch.tensor(self.image_std, dtype=torch.float32, device=x.device)
        if rescale and self.do_normalize:
            # the DPT processor fuses the two: (x - mean / f) / (std / f); same arithmetic, same float rounding
            return tvF.normalize(x, mean * (1.0 / self.rescale_factor), std * (1.0 / self.rescale_factor))
        if rescale:
            x = x * self.rescale_factor
        return tvF.normalize(x, mean, std) if self.do_normalize else x

    def _dpt(self, image: torch.Tensor) -> tuple[torch.Tensor, Axis, Axis]:
        from torchvision.transforms.v2 import functional as tvF

        h, w = image.shape[-2:]
        ay, ax = Axis(), Axis()
        if self.do_resize:
            nh, nw = self.resized_size(h, w)
            # resized as uint8, antialiased, like the processor (torchvision rounds the result back to uint8)
            image = tvF.resize(
                image, [nh, nw], interpolation=tvF.InterpolationMode(_RESAMPLE[self.resample]), antialias=True
            )
            ay, ax = ay.then(_resize_axis(h, nh)), ax.then(_resize_axis(w, nw))
        x = self._normalize(image.to(torch.float32), self.do_rescale)
        if self.do_pad and self.size_divisor:
            x, ay, ax = _pad_to(x, self.size_divisor, ay, ax)
        return _pad_to(x, self.multiple, ay, ax)

    def _zoedepth(self, image: torch.Tensor) -> tuple[torch.Tensor, Axis, Axis]:
        from torchvision.transforms.v2 import functional as tvF

        h, w = image.shape[-2:]
        ay, ax = Axis(), Axis()
        x = image.to(torch.float32)
        if self.do_rescale:
            x = x * self.rescale_factor
        if self.do_pad:
            # ZoeDepth's reflect padding against border artefacts: int(sqrt(side / 2) * 3) on each side
            ph, pw = int(np.sqrt(h / 2) * 3), int(np.sqrt(w / 2) * 3)
            if ph >= h or pw >= w:
                raise ValueError(f"ZoeDepth: image {h}x{w} is too small for its reflect padding ({ph}, {pw})")
            x = tvF.pad(x, padding=[pw, ph], padding_mode="reflect")
            ay, ax = ay.then(Axis(1.0, ph)), ax.then(Axis(1.0, pw))
            h, w = h + 2 * ph, w + 2 * pw
        if self.do_resize:
            nh, nw = self.resized_size(h, w)
            # ZoeDepth's processor resizes the float image with align_corners=True (not antialiased)
            x = F.interpolate(x[None], (nh, nw), mode=_RESAMPLE[self.resample], align_corners=True)[0]
            ay, ax = ay.then(_resize_axis(h, nh, True)), ax.then(_resize_axis(w, nw, True))
        x = self._normalize(x, rescale=False)
        return _pad_to(x, self.multiple, ay, ax)


def _pad_to(x: torch.Tensor, multiple: int, ay: Axis, ax: Axis) -> tuple[torch.Tensor, Axis, Axis]:
    """Centre zero padding of a ``(3, h, w)`` tensor to a multiple of ``multiple``."""
    (top, bottom), (left, right) = _center_pad(x.shape[-2], multiple), _center_pad(x.shape[-1], multiple)
    if top or bottom or left or right:
        x = F.pad(x, (left, right, top, bottom))
    return x, ay.then(Axis(1.0, top)), ax.then(Axis(1.0, left))


def sample_back(
    pred: torch.Tensor, net_hw: tuple[int, int], ay: Axis, ax: Axis, out_hw: tuple[int, int]
) -> torch.Tensor:
    """Bilinear resampling of predictions ``(B, h', w')`` that cover the network input ``net_hw`` onto the image's
    ``(H, W)`` pixels, whose centres map into the network input by ``ay``, ``ax``: one interpolation, the same as
    resizing the prediction to the network input (``align_corners=False``), undoing the padding and resizing to
    ``(H, W)``, without the rounding of the intermediate steps."""
    b = pred.shape[0]
    # image pixel centre -> network input centre; the prediction spans the network input, so in grid_sample's
    # [-1, 1] edge coordinates (align_corners=False) a network-input centre c sits at (c + 0.5) / size * 2 - 1.
    # Computed in float64 on the CPU (not every device has float64), then moved.
    ys = torch.arange(out_hw[0], dtype=torch.float64) * ay.a + ay.b
    xs = torch.arange(out_hw[1], dtype=torch.float64) * ax.a + ax.b
    gy = ((ys + 0.5) / net_hw[0] * 2 - 1).to(device=pred.device, dtype=torch.float32)
    gx = ((xs + 0.5) / net_hw[1] * 2 - 1).to(device=pred.device, dtype=torch.float32)
    grid = torch.stack(torch.broadcast_tensors(gx[None, :], gy[:, None]), dim=-1)
    out = F.grid_sample(
        pred[:, None], grid[None].expand(b, -1, -1, -1), mode="bilinear", padding_mode="border", align_corners=False
    )
    return out[:, 0]
