"""What a camera makes of the exact renders: the depth a depth sensor gives and the colour image a
colour camera gives (sim-to-real randomisation). Both only take the rendered arrays and a passed
random generator; the labels, the mask and the NOCS map never go through here.

Depth (:func:`sensor_depth`, metres in and out; the writer quantises to millimetres afterwards):

* noise growing with the square of the depth (structured light / stereo: ``sigma = a z^2``), spatially
  correlated over a few pixels as a stereo matcher's window makes it (a coarse Gaussian field, upsampled);
* holes at depth edges (occlusion boundaries and silhouettes against the background), on very dark
  (IR-absorbing) and on saturated specular surfaces (clustered by a smooth random field), and a few
  random blobs.

Colour (:func:`camera_image`, uint8 RGB in and out), in a camera's order: exposure and white balance,
defocus (Gaussian) or motion blur (a line kernel), signal-dependent sensor noise (drawn at half
resolution and upsampled: demosaicing spreads a sensor's noise over neighbouring pixels), saturation,
and a JPEG encode/decode at a random quality (Pillow).
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image, ImageFilter
from scipy.ndimage import maximum_filter, minimum_filter

from monodiff9d.data.synthetic.config import SynthConfig

_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)  # ITU-R BT.601, as JPEG's Y
_DARK, _BRIGHT = 0.06, 0.97  # luma below / above which a surface may return no depth
_FIELD_CELL_PX = 12  # the hole clusters' size
_DEPTH_NOISE_CELL_PX = 3  # the depth noise's correlation length


def _coarse_grid(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Uniform random values on a grid of one point per :data:`_FIELD_CELL_PX` pixels (and one more each way)."""
    h, w = shape
    return rng.random((h // _FIELD_CELL_PX + 2, w // _FIELD_CELL_PX + 2), dtype=np.float32)


def _upsample(grid: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear upsampling of ``grid`` over the image, (H, W) float32 (Pillow's resize: a tenth of scipy's zoom's
    time here)."""
    h, w = shape
    img = Image.fromarray(np.ascontiguousarray(grid, dtype=np.float32), mode="F")
    return np.asarray(img.resize((w, h), Image.Resampling.BILINEAR), dtype=np.float32)


def _correlated_noise(rng: np.random.Generator, shape: tuple[int, int], cell: int) -> np.ndarray:
    """Zero-mean Gaussian noise (H, W) float32 of unit standard deviation, correlated over about ``cell`` pixels: a
    Gaussian grid of one value per ``cell`` pixels, upsampled bilinearly, rescaled to unit variance."""
    h, w = shape
    n = _upsample(rng.standard_normal((-(-h // cell), -(-w // cell)), dtype=np.float32), shape)
    return n / max(float(n.std()), 1e-6)


def depth_edges(depth: np.ndarray) -> np.ndarray:
    """(H, W) bool: valid pixels whose 3x3 neighbourhood jumps by more than 2 cm + 2 % of their depth (an
    object's silhouette, an occlusion boundary, or a pixel next to one without depth)."""
    jump = maximum_filter(depth, size=3) - minimum_filter(depth, size=3)
    return (depth > 0) & (jump > 0.02 + 0.02 * depth)


def sensor_depth(depth: np.ndarray, rgb: np.ndarray, config: SynthConfig, rng: np.random.Generator) -> np.ndarray:
    """The depth a sensor would give for the exact ``depth`` (H, W) float metres (0 = none) of the rendered colour
    ``rgb`` (H, W, 3) uint8 (before the camera effects: what the surfaces are); (H, W) float32 metres.

    ``config.depth_noise`` (``a`` of ``sigma = a z^2``), ``depth_edge_holes``, ``depth_surface_holes`` and
    ``depth_hole_blobs`` set the effects (see :class:`~monodiff9d.data.synthetic.config.SynthConfig`). Surface
    holes come in clusters about :data:`_FIELD_CELL_PX` pixels wide covering about ``depth_surface_holes`` of the
    dark and bright pixels; a blob is a ragged ellipse of 3 px to 5 % of the image's side. The draws come in a
    fixed order whatever the values, so a value changes only its own effect.
    """
    d = np.asarray(depth, dtype=np.float32)
    H, W = d.shape
    valid = d > 0
    noise = _correlated_noise(rng, (H, W), _DEPTH_NOISE_CELL_PX)
    edge_draw = rng.random((H, W), dtype=np.float32)
    surface_grid = _coarse_grid(rng, (H, W))
    ragged_grid = _coarse_grid(rng, (H, W))
    n_blobs = int(rng.integers(config.depth_hole_blobs[0], config.depth_hole_blobs[1] + 1))
    blobs = [
        (rng.random(2) * (W, H), rng.uniform(3.0, 0.05 * max(H, W), 2), rng.uniform(0, np.pi)) for _ in range(n_blobs)
    ]

    out = d + np.float32(config.depth_noise) * d * d * noise
    out = np.where(valid, np.maximum(out, np.float32(1e-3)), np.float32(0))  # noise never makes "no depth"
    holes = depth_edges(d) & (edge_draw < config.depth_edge_holes)
    if config.depth_surface_holes > 0:
        luma = rgb.astype(np.float32) @ _LUMA
        dark_or_glare = (luma < 255 * _DARK) | (luma > 255 * _BRIGHT)
        clusters = _upsample((surface_grid < config.depth_surface_holes).astype(np.float32), (H, W)) > 0.5
        holes |= dark_or_glare & clusters
    if blobs:
        ragged = _upsample(ragged_grid, (H, W))
        for (cu, cv), (ru, rv), a in blobs:
            r = 1.5 * max(ru, rv)  # the window holding the blob (its ragged border stays within 1.2 radii)
            u0, u1 = max(int(cu - r), 0), min(int(cu + r) + 1, W)
            v0, v1 = max(int(cv - r), 0), min(int(cv + r) + 1, H)
            if u0 >= u1 or v0 >= v1:
                continue
            vv, uu = np.mgrid[v0:v1, u0:u1].astype(np.float32)
            x = (uu - cu) * np.cos(a) + (vv - cv) * np.sin(a)
            y = -(uu - cu) * np.sin(a) + (vv - cv) * np.cos(a)
            holes[v0:v1, u0:u1] |= (x / ru) ** 2 + (y / rv) ** 2 < 0.6 + 0.8 * ragged[v0:v1, u0:u1]
    out[holes] = 0.0
    return out


def image_effects(config: SynthConfig) -> bool:
    """Whether :func:`camera_image` changes anything under ``config``."""
    return bool(
        config.exposure_ev != (0.0, 0.0)
        or config.white_balance > 0
        or config.blur_probability > 0
        or config.motion_blur_probability > 0
        or config.image_noise[1] > 0
        or config.saturation != (1.0, 1.0)
        or config.jpeg_probability > 0
    )


def _motion_blur(img: np.ndarray, length: float, angle: float) -> np.ndarray:
    """Average of the image shifted along a line of ``length`` pixels at ``angle`` (radians), (H, W, 3) float."""
    k = max(2, round(float(length)))
    t = (np.arange(k) / (k - 1) - 0.5) * length
    du, dv = np.round(t * np.cos(angle)).astype(int), np.round(t * np.sin(angle)).astype(int)
    p = int(max(np.abs(du).max(), np.abs(dv).max()))
    H, W = img.shape[:2]
    padded = np.pad(img, ((p, p), (p, p), (0, 0)), mode="edge")
    acc = np.zeros_like(img)
    for a, b in zip(du, dv, strict=True):
        acc += padded[p + b : p + b + H, p + a : p + a + W]
    return acc / k


def camera_image(rgb: np.ndarray, config: SynthConfig, rng: np.random.Generator) -> np.ndarray:
    """What a colour camera makes of the rendered ``rgb`` (H, W, 3) uint8: the effects of ``config`` (exposure,
    white balance, defocus or motion blur, noise, saturation, JPEG), (H, W, 3) uint8. ``rgb`` itself when the
    config asks for none. Every parameter is drawn first, in a fixed order."""
    if not image_effects(config):
        return rgb
    ev = rng.uniform(*config.exposure_ev)
    wb = 1.0 + rng.uniform(-config.white_balance, config.white_balance, 2)
    defocus = rng.random() < config.blur_probability
    sigma = rng.uniform(*config.blur_sigma_px)
    motion = rng.random() < config.motion_blur_probability
    length, angle = rng.uniform(*config.motion_blur_px), rng.uniform(0, np.pi)
    noise_std = rng.uniform(*config.image_noise)
    sat = rng.uniform(*config.saturation)
    jpeg = rng.random() < config.jpeg_probability
    quality = int(rng.integers(config.jpeg_quality[0], config.jpeg_quality[1] + 1))

    gain = (2.0**ev * np.array([wb[0], 1.0, wb[1]])).astype(np.float32)
    x = rgb.astype(np.float32)
    x *= gain
    np.clip(x, 0.0, 255.0, out=x)
    if defocus and sigma > 0:
        blurred = Image.fromarray(np.round(x).astype(np.uint8)).filter(ImageFilter.GaussianBlur(float(sigma)))
        x = np.array(blurred, dtype=np.float32)
    if motion:
        x = _motion_blur(x, length, angle)
    if noise_std > 0:
        # shot noise grows with the signal, read noise does not: variance ~ 0.2 + 0.8 * signal
        std = np.sqrt(np.float32(0.2) + x * np.float32(0.8 / 255.0))
        std *= np.float32(255.0 * noise_std)
        H, W = x.shape[:2]
        n = np.stack([_correlated_noise(rng, (H, W), 2) for _ in range(3)], axis=-1)
        x = x + std * n
    if sat != 1.0:
        grey = (x @ _LUMA)[..., None]
        x = grey + np.float32(sat) * (x - grey)
    np.clip(x, 0, 255, out=x)
    out = np.rint(x).astype(np.uint8)
    if jpeg:
        buf = io.BytesIO()
        Image.fromarray(out).save(buf, format="JPEG", quality=quality)
        buf.seek(0)
        with Image.open(buf) as im:
            out = np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
    return out
