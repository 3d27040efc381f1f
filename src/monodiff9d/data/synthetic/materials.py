"""Random materials and procedural textures (numpy only, all randomness from a passed generator).

Textures are small RGB ``uint8`` images that the renderer samples with linear filtering: the
object textures by the part's mapping (triplanar or cylindrical, in NOCS coordinates), the table,
floor and wall textures by metric plane coordinates, the background as a screen-filling image.

:class:`MaterialStyle` carries the configured ranges (:attr:`SynthConfig.specular`, ``shininess``,
``texture_kinds``); colours span the whole HSV cone, near-black and near-white included.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import zoom


@dataclass(frozen=True)
class MaterialStyle:
    """What materials are drawn from.

    Attributes:
        specular: (min, max) specular strength of ordinary parts, uniform.
        shininess: (min, max) Blinn-Phong exponent, log-uniform (rough to polished).
        kinds: the pattern kinds (:data:`~monodiff9d.data.synthetic.config.TEXTURE_KINDS`).
    """

    specular: tuple[float, float] = (0.0, 1.0)
    shininess: tuple[float, float] = (2.0, 256.0)
    kinds: tuple[str, ...] = ("solid", "noise", "stripes", "checker", "dots")


@dataclass(frozen=True)
class Material:
    """Surface appearance of a part.

    Attributes:
        texture: (H, W, 3) uint8 albedo image, sRGB-ish values used linearly.
        tex_scale: texture repeats per NOCS unit (triplanar) or per turn (cylindrical).
        specular: specular strength in [0, 1] (0 = matte).
        shininess: Blinn-Phong exponent.
    """

    texture: np.ndarray
    tex_scale: float
    specular: float
    shininess: float


def _colour(rng: np.random.Generator, dark: bool = False) -> np.ndarray:
    """A random RGB colour in [0, 1] from HSV: any hue, greys to full saturation, near-black to near-white
    (real products are often black or white, which a mid-value-only palette never shows)."""
    h = rng.random()
    s = rng.uniform(0.0, 0.3) if rng.random() < 0.3 else rng.uniform(0.4, 1.0)
    v = rng.uniform(0.03, 0.35) if dark else rng.uniform(0.04, 1.0) ** 0.7  # leaning bright, as photos do
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return np.array([(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i])


def value_noise(rng: np.random.Generator, shape: tuple[int, int], cells: int) -> np.ndarray:
    """Smooth noise in [0, 1], (H, W) float: a ``cells``-wide random grid upsampled cubically.

    The grid wraps around, so the noise tiles seamlessly (textures are sampled with repeat)."""
    g = rng.random((cells, cells))
    z = zoom(g, (shape[0] / cells, shape[1] / cells), order=3, mode="grid-wrap", grid_mode=True)
    z = z[: shape[0], : shape[1]]
    lo, hi = z.min(), z.max()
    return (z - lo) / max(hi - lo, 1e-9)


def _to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)


def fractal_noise(rng: np.random.Generator, shape: tuple[int, int], octaves: int = 4) -> np.ndarray:
    """Multi-octave value noise in [0, 1] (each octave twice the cells and half the weight): cloud-like."""
    out = np.zeros(shape)
    base = int(rng.integers(2, 6))
    for k in range(octaves):
        out += 0.5**k * value_noise(rng, shape, min(base * 2**k, max(shape)))
    lo, hi = out.min(), out.max()
    return (out - lo) / max(hi - lo, 1e-9)


def _palette(rng: np.random.Generator, w: np.ndarray, n: int) -> np.ndarray:
    """Map ``w`` (H, W) in [0, 1] through a random ``n``-colour ramp; (H, W, 3)."""
    cols = np.stack([_colour(rng) for _ in range(n)])
    x = np.clip(w, 0, 1) * (n - 1)
    i = np.minimum(np.floor(x).astype(int), n - 2)
    f = (x - i)[..., None]
    return cols[i] * (1 - f) + cols[i + 1] * f


def pattern(rng: np.random.Generator, size: int = 128, kinds: tuple[str, ...] | None = None) -> np.ndarray:
    """A random pattern of one of ``kinds``, (size, size, 3) float in [0, 1]; every pattern tiles.

    Kinds: solid, noise, stripes, checker, dots (generator 1.x's; the default), fractal (multi-octave noise
    through a 2-4 colour ramp), gradient, marble (veins), plaid (crossed stripes of 2-3 colours), camo
    (thresholded noise in 3 colours), image (a procedural picture: independent fractal noise per channel,
    blurred shapes on it).
    """
    kinds = kinds or ("solid", "noise", "stripes", "checker", "dots")
    c1, c2 = _colour(rng), _colour(rng)
    yy, xx = np.mgrid[0:size, 0:size] / size
    kind = kinds[int(rng.integers(0, len(kinds)))]
    img = None
    if kind == "solid":
        w = np.zeros((size, size))
    elif kind == "noise":
        w = value_noise(rng, (size, size), int(rng.integers(3, 10)))
    elif kind == "stripes":
        n = int(rng.integers(2, 9))
        w = (np.sin(2 * np.pi * n * (yy if rng.random() < 0.5 else xx)) > rng.uniform(-0.6, 0.6)).astype(float)
    elif kind == "checker":
        n = int(rng.integers(2, 8))
        w = ((np.floor(xx * n) + np.floor(yy * n)) % 2).astype(float)
    elif kind == "dots":
        n = int(rng.integers(3, 9))
        d = np.hypot((xx * n) % 1 - 0.5, (yy * n) % 1 - 0.5)
        w = (d < rng.uniform(0.15, 0.4)).astype(float)
    elif kind == "fractal":
        img = _palette(rng, fractal_noise(rng, (size, size)), int(rng.integers(2, 5)))
    elif kind == "gradient":
        n = int(rng.integers(1, 3))  # whole periods, so the texture tiles
        t = 0.5 - 0.5 * np.cos(2 * np.pi * n * (yy if rng.random() < 0.5 else xx + yy))
        img = _palette(rng, t, int(rng.integers(2, 4)))
    elif kind == "marble":
        n = value_noise(rng, (size, size), int(rng.integers(3, 8)))
        k = int(rng.integers(1, 4))
        w = np.abs(np.sin(2 * np.pi * k * (xx + yy) + rng.uniform(3, 8) * n)) ** rng.uniform(2, 8)
    elif kind == "plaid":
        cols = [_colour(rng) for _ in range(int(rng.integers(2, 4)))]
        img = np.broadcast_to(cols[0], (size, size, 3)).copy()
        for c in cols[1:]:
            n, width = int(rng.integers(2, 7)), rng.uniform(0.1, 0.4)
            band_x = ((xx * n) % 1 < width)[..., None]
            band_y = ((yy * n) % 1 < width)[..., None]
            img = np.where(band_x, 0.5 * img + 0.5 * c, img)
            img = np.where(band_y, 0.5 * img + 0.5 * c, img)
    elif kind == "camo":
        n = value_noise(rng, (size, size), int(rng.integers(3, 7)))
        cols = np.stack([_colour(rng) for _ in range(3)])
        img = cols[np.digitize(n, sorted(rng.uniform(0.25, 0.75, 2)))]
    elif kind == "image":
        img = np.stack([fractal_noise(rng, (size, size)) for _ in range(3)], axis=-1)
        img = 0.6 * img + 0.4 * _colour(rng)  # colourful, but with a dominant tint as real prints have
        for _ in range(int(rng.integers(2, 7))):
            cx, cy, r = rng.random(), rng.random(), rng.uniform(0.05, 0.25)
            dx, dy = (xx - cx + 0.5) % 1 - 0.5, (yy - cy + 0.5) % 1 - 0.5  # wrapped, so it tiles
            m = np.clip(1.5 - np.hypot(dx, dy) / r, 0, 1)[..., None]
            img = img * (1 - m) + _colour(rng) * m
        img = np.clip(img, 0, 1)
    else:
        raise ValueError(f"pattern: unknown kind {kind!r}")
    if img is None:
        img = c1 * (1 - w[..., None]) + c2 * w[..., None]
    grain = value_noise(rng, (size, size), 16)[..., None]
    return np.clip(img * (0.9 + 0.2 * grain), 0, 1)


def label_texture(
    rng: np.random.Generator, band: tuple[float, float], size: int = 128, kinds: tuple[str, ...] | None = None
) -> np.ndarray:
    """A cylindrical-label texture: a base colour with a printed band between heights ``band``.

    Rows are heights (row 0 = v 0, the bottom); the band carries a random print (stripes, blocks
    like text lines, a logo disc) so the label is not rotationally uniform.
    """
    base = pattern(rng, size, kinds) if rng.random() < 0.3 else np.broadcast_to(_colour(rng), (size, size, 3)).copy()
    v0, v1 = (round(b * size) for b in band)
    v0, v1 = max(v0, 0), min(max(v1, v0 + 1), size)
    lab = pattern(rng, size, kinds)[v0:v1]
    h = v1 - v0
    # Text-like blocks and a disc: give the label a front.
    ink = _colour(rng, dark=True)
    for _ in range(int(rng.integers(2, 6))):
        r0, w = int(rng.integers(0, max(h - 2, 1))), int(rng.integers(1, max(h // 6, 2)))
        c0, cw = int(rng.integers(0, size // 2)), int(rng.integers(size // 8, size // 2))
        lab[r0 : r0 + w, c0 : c0 + cw] = ink
    yy, xx = np.mgrid[0:h, 0:size]
    cx, cy, rr = rng.uniform(0.2, 0.8) * size, h / 2, rng.uniform(0.2, 0.45) * h
    lab[np.hypot(xx - cx, yy - cy) < rr] = _colour(rng)
    base[v0:v1] = lab
    return base


def random_material(
    rng: np.random.Generator,
    role: str,
    label_band: tuple[float, float] | None = None,
    style: MaterialStyle | None = None,
) -> Material:
    """A material for a part of the given role (see :class:`monodiff9d.data.synthetic.meshes.Part`).

    Ordinary parts draw specular strength and shininess from ``style``'s ranges (shininess log-uniform);
    screens, lenses, keys, grips and metal keep role-specific looks. ``style`` None: :class:`MaterialStyle`'s
    defaults.
    """
    style = style or MaterialStyle()
    spec = float(rng.uniform(*style.specular))
    lo, hi = np.log(style.shininess[0]), np.log(style.shininess[1])
    shin = float(np.exp(rng.uniform(lo, hi)))
    scale = float(rng.uniform(0.7, 2.5))
    if role == "label" and label_band is not None:
        tex = label_texture(rng, label_band, kinds=style.kinds)
        scale = 1.0  # a label wraps exactly once
    elif role in ("screen", "keys", "lens", "grip"):
        c = _colour(rng, dark=True) * rng.uniform(0.3, 1.0)
        tex = np.clip(c + 0.05 * value_noise(rng, (32, 32), 4)[..., None], 0, 1)
        spec, shin = (0.8, 80.0) if role in ("screen", "lens") else (0.1, 8.0)
    elif role == "metal":
        g = rng.uniform(0.4, 0.85)
        tex = np.clip(np.full((32, 32, 3), g) * (0.9 + 0.2 * _colour(rng)), 0, 1)
        spec, shin = float(rng.uniform(0.6, 1.0)), float(rng.uniform(40, 150))
    else:
        tex = pattern(rng, kinds=style.kinds)
    return Material(_to_u8(tex), scale, spec, shin)


def table_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """A table top: wood grain, tiles, marble-like noise or a plain cloth; (size, size, 3) uint8."""
    yy, xx = np.mgrid[0:size, 0:size] / size
    c1, c2 = _colour(rng), _colour(rng)
    kind = rng.integers(0, 4)
    n = value_noise(rng, (size, size), int(rng.integers(4, 12)))
    if kind == 0:  # wood: stretched rings
        w = 0.5 + 0.5 * np.sin(2 * np.pi * (xx * int(rng.integers(4, 13)) + 3 * n))  # integer: tiles
        c1, c2 = np.array([0.55, 0.36, 0.2]) * rng.uniform(0.6, 1.3), np.array([0.35, 0.2, 0.1]) * rng.uniform(0.6, 1.3)
    elif kind == 1:  # tiles with grout
        k = int(rng.integers(2, 6))
        gx, gy = (xx * k) % 1, (yy * k) % 1
        w = ((gx < 0.04) | (gy < 0.04)).astype(float) + 0.2 * n
    elif kind == 2:  # marble
        w = np.abs(np.sin(2 * np.pi * (xx + yy) * int(rng.integers(1, 5)) + 6 * n)) ** 3
    else:  # cloth
        w = 0.3 * n + 0.15 * (np.sin(2 * np.pi * 64 * xx) * np.sin(2 * np.pi * 64 * yy) > 0)
    img = c1 * (1 - w[..., None]) + c2 * w[..., None]
    return _to_u8(np.clip(img, 0, 1))


def background_image(rng: np.random.Generator, width: int = 160, height: int = 120) -> np.ndarray:
    """A procedural backdrop, (H, W, 3) uint8: cluttered boxes on a gradient (generator 1.x's), a blurred
    photo-like noise picture, out-of-focus light discs (bokeh) or shelves of coloured blocks."""
    yy, xx = np.mgrid[0:height, 0:width] / np.array([height, width])[:, None, None]
    kind = int(rng.integers(0, 4))
    top, bot = _colour(rng), _colour(rng)
    img = top * (1 - yy[..., None]) + bot * yy[..., None]
    if kind == 0:  # clutter
        for _ in range(int(rng.integers(3, 12))):
            x0, y0 = rng.random(2)
            w, h = rng.uniform(0.05, 0.4, size=2)
            m = (xx > x0) & (xx < x0 + w) & (yy > y0) & (yy < y0 + h)
            img[m] = img[m] * 0.3 + 0.7 * _colour(rng)
    elif kind == 1:  # photo-like noise
        img = 0.4 * img + 0.6 * _palette(rng, fractal_noise(rng, (height, width), 5), int(rng.integers(3, 6)))
    elif kind == 2:  # bokeh
        for _ in range(int(rng.integers(8, 30))):
            cx, cy, r = rng.random(), rng.random(), rng.uniform(0.02, 0.12)
            m = np.clip((r - np.hypot(xx - cx, (yy - cy) * height / width)) / (0.3 * r), 0, 1)[..., None]
            img = img * (1 - 0.6 * m) + 0.6 * m * np.clip(_colour(rng) * 1.3, 0, 1)
    else:  # shelves
        rows = int(rng.integers(2, 5))
        for r in range(rows):
            y0 = r / rows
            x = 0.0
            while x < 1.0:
                w = rng.uniform(0.02, 0.12)
                h = rng.uniform(0.3, 0.9) / rows
                m = (xx >= x) & (xx < x + w) & (yy > y0 + 1.0 / rows - h) & (yy < y0 + 1.0 / rows)
                img[m] = _colour(rng)
                x += w + rng.uniform(0.0, 0.03)
            img[(yy > y0 + 1.0 / rows - 0.02) & (yy < y0 + 1.0 / rows)] = 0.5 * top
    img *= (0.8 + 0.4 * value_noise(rng, (height, width), 6))[..., None]
    return _to_u8(np.clip(img, 0, 1))


def wall_texture(rng: np.random.Generator, size: int = 128) -> np.ndarray:
    """A wall: paint (a colour with faint noise), wallpaper (a pattern), bricks or panels; (size, size, 3) uint8
    (sampled with planar mapping in metres by the renderer)."""
    yy, xx = np.mgrid[0:size, 0:size] / size
    c = _colour(rng)
    kind = int(rng.integers(0, 4))
    n = value_noise(rng, (size, size), int(rng.integers(4, 12)))
    if kind == 0:  # paint
        img = c * (0.92 + 0.08 * n[..., None])
    elif kind == 1:  # wallpaper
        img = pattern(rng, size, ("stripes", "dots", "plaid", "fractal", "checker"))
    elif kind == 2:  # bricks: rows of 4, every other row shifted by half a brick
        k = 4
        row = np.floor(yy * 2 * k)
        bx = (xx * k + 0.5 * (row % 2)) % 1
        by = (yy * 2 * k) % 1
        mortar = (bx < 0.05) | (by < 0.1)
        brick = np.array([0.55, 0.25, 0.18]) * rng.uniform(0.6, 1.3) if rng.random() < 0.6 else c
        img = np.where(mortar[..., None], np.full(3, rng.uniform(0.5, 0.85)), brick * (0.8 + 0.3 * n[..., None]))
    else:  # panels
        k = int(rng.integers(1, 4))
        edge = ((xx * k) % 1 < 0.03) | ((yy * k) % 1 < 0.03)
        img = np.where(edge[..., None], c * 0.6, c * (0.9 + 0.1 * n[..., None]))
    return _to_u8(np.clip(img, 0, 1))
