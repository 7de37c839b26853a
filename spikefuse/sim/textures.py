"""Pre-baked procedural textures with mip-maps, for the ray caster.

Every texture is a square, tileable (periodic) single-channel **albedo modulation** of mean ~1
(an object's linear RGB colour is multiplied by it), ``TEX_SIZE × TEX_SIZE`` texels. Noise
textures are spectral syntheses (white noise shaped by ``1/f^β`` in the Fourier domain, so they
tile seamlessly); patterned ones (bricks, planks, tiles) are built on the same periodic grid.

Mip-maps (2×2 box averages down to 1×1) are packed into one float32 array ``(n_tex, total)``
with level ``l`` (size ``TEX_SIZE >> l``) starting at ``offsets[l]``; the renderer blends
levels chosen from each pixel's footprint, so distant textured surfaces do not alias (a
shimmering ground would make a DVS fire everywhere).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TEX_SIZE = 256
TEX_LEVELS = 9  # 256 … 1

TEXTURE_NAMES = (
    "flat", "grass", "forest_floor", "bark", "leaves", "needles", "clouds", "concrete",
    "bricks", "planks", "tiles", "cardboard", "poster", "dirt",
)
"""Names of the textures every bank holds, in index order."""


def texture_index(name: str) -> int:
    """Index of texture ``name`` in a bank (see :data:`TEXTURE_NAMES`)."""
    try:
        return TEXTURE_NAMES.index(name)
    except ValueError:
        raise ValueError(f"unknown texture {name!r}; known: {', '.join(TEXTURE_NAMES)}") from None


def spectral_noise(rng: np.random.Generator, size: int, beta: float,
                   stretch: tuple[float, float] = (1.0, 1.0), f_min: float = 1.0) -> np.ndarray:
    """Periodic ``1/f^β`` noise, zero mean, unit standard deviation.

    Args:
        rng: the generator.
        size: side in texels.
        beta: spectral slope (larger = smoother).
        stretch: divisors of the (row, column) frequencies: ``(1, 8)`` gives column
            frequencies the amplitude of 8× lower ones, so the texture varies ~8× faster
            along a row than down a column: vertical streaks.
        f_min: lowest frequency kept (cycles per texture), to avoid a dominant DC-like blob.

    Returns:
        float64 ``(size, size)``.
    """
    white = rng.standard_normal((size, size))
    spec = np.fft.fft2(white)
    fy = np.fft.fftfreq(size)[:, None] * size / stretch[0]
    fx = np.fft.fftfreq(size)[None, :] * size / stretch[1]
    f = np.sqrt(fx * fx + fy * fy)
    amp = np.where(f >= f_min, 1.0 / np.maximum(f, 1e-9) ** beta, 0.0)
    out = np.real(np.fft.ifft2(spec * amp))
    out -= out.mean()
    sd = out.std()
    return out / sd if sd > 0 else out


def _modulation(x: np.ndarray, contrast: float) -> np.ndarray:
    """Maps zero-mean unit-sd noise to a positive modulation of mean ~1 and given contrast."""
    return np.clip(1.0 + contrast * x, 0.15, 3.0)


def _bake(name: str, rng: np.random.Generator, s: int) -> np.ndarray:
    yy, xx = np.mgrid[0:s, 0:s] / s
    if name == "flat":
        return np.ones((s, s))
    if name == "grass":
        base = spectral_noise(rng, s, 1.0, f_min=2)
        blades = spectral_noise(rng, s, 0.3, stretch=(3.0, 1.0), f_min=8)
        return _modulation(0.7 * base + 0.4 * blades, 0.3)
    if name == "dirt":
        return _modulation(spectral_noise(rng, s, 1.3, f_min=1) + 0.3 * spectral_noise(
            rng, s, 0.2, f_min=16), 0.4)
    if name == "forest_floor":
        base = spectral_noise(rng, s, 1.2, f_min=1)
        leaves = spectral_noise(rng, s, 0.6, f_min=6)
        blobs = np.tanh(2.5 * leaves)
        return _modulation(0.5 * base + 0.6 * blobs, 0.45)
    if name == "bark":
        # vertical furrows: long along v (rows = height), thin along u (columns = around)
        furrows = spectral_noise(rng, s, 1.2, stretch=(1.0, 8.0), f_min=3)
        grain = spectral_noise(rng, s, 0.4, f_min=16)
        return _modulation(np.tanh(1.5 * furrows) + 0.3 * grain, 0.45)
    if name == "leaves":
        clumps = spectral_noise(rng, s, 1.0, f_min=3)
        fine = spectral_noise(rng, s, 0.5, f_min=12)
        return _modulation(np.tanh(2.0 * clumps) + 0.5 * fine, 0.5)
    if name == "needles":
        clumps = spectral_noise(rng, s, 0.9, stretch=(1.0, 2.0), f_min=4)
        fine = spectral_noise(rng, s, 0.3, f_min=16)
        return _modulation(np.tanh(1.5 * clumps) + 0.6 * fine, 0.5)
    if name == "clouds":
        c = spectral_noise(rng, s, 1.6, f_min=1)
        return 1.0 + 0.25 * np.tanh(1.2 * c)
    if name == "concrete":
        return _modulation(spectral_noise(rng, s, 1.1, f_min=2) + 0.4 * spectral_noise(
            rng, s, 0.1, f_min=32), 0.15)
    if name == "bricks":
        rows = 8
        cols = 4
        r = np.floor(yy * rows)
        u = xx * cols + 0.5 * (r % 2)
        fu = u - np.floor(u)
        fv = yy * rows - r
        mortar = (fu < 0.04) | (fv < 0.08)
        brick_tone = rng.uniform(0.75, 1.25, size=(rows, cols + 1))
        tone = brick_tone[r.astype(int) % rows, np.floor(u).astype(int) % (cols + 1)]
        out = np.where(mortar, 1.5, tone) * _modulation(spectral_noise(rng, s, 0.5, f_min=8),
                                                        0.12)
        return out
    if name == "planks":
        n = 6
        r = np.floor(xx * n)
        grain = spectral_noise(rng, s, 1.0, stretch=(1.0, 10.0), f_min=2)
        tone = rng.uniform(0.8, 1.2, size=n)[r.astype(int) % n]
        gap = (xx * n - r) < 0.03
        return np.where(gap, 0.35, tone * _modulation(grain, 0.2))
    if name == "tiles":
        n = 4
        fu = xx * n - np.floor(xx * n)
        fv = yy * n - np.floor(yy * n)
        grout = (fu < 0.03) | (fv < 0.03)
        return np.where(grout, 0.55, 1.05) * _modulation(spectral_noise(rng, s, 0.8, f_min=4),
                                                         0.06)
    if name == "cardboard":
        return _modulation(spectral_noise(rng, s, 1.0, stretch=(1.0, 6.0), f_min=2), 0.12)
    if name == "poster":
        # big high-contrast blocks and stripes (posters, screens, signs)
        out = np.full((s, s), 1.0)
        for _ in range(10):
            x0, y0 = rng.integers(0, s, size=2)
            w, h = rng.integers(s // 10, s // 3, size=2)
            val = rng.choice([0.25, 0.5, 1.6, 2.2])
            ys = (np.arange(y0, y0 + h) % s)[:, None]
            xs = (np.arange(x0, x0 + w) % s)[None, :]
            out[ys, xs] = val
        return out * _modulation(spectral_noise(rng, s, 1.0, f_min=2), 0.08)
    raise ValueError(f"unknown texture {name!r}")


def build_mips(tex: np.ndarray) -> list[np.ndarray]:
    """Mip pyramid of a square power-of-two texture (2×2 box averages), largest first."""
    levels = [np.asarray(tex, dtype=np.float64)]
    while levels[-1].shape[0] > 1:
        t = levels[-1]
        levels.append(0.25 * (t[0::2, 0::2] + t[1::2, 0::2] + t[0::2, 1::2] + t[1::2, 1::2]))
    return levels


@dataclass(frozen=True, eq=False)
class TextureBank:
    """Baked textures and their packed mip-maps.

    Attributes:
        names: texture names, in index order.
        mips: float32 ``(n_tex, total)`` packed pyramids (level ``l`` at ``offsets[l]``, row-major
            ``(TEX_SIZE >> l)²``).
        offsets: int64 ``(TEX_LEVELS,)`` level offsets.
        size: side of level 0 in texels.
    """

    names: tuple[str, ...]
    mips: np.ndarray
    offsets: np.ndarray
    size: int

    def level0(self, name: str) -> np.ndarray:
        """Level 0 of texture ``name``, ``(size, size)`` float32 (a view)."""
        i = self.names.index(name)
        return self.mips[i, : self.size * self.size].reshape(self.size, self.size)


def bake_textures(seed: int, size: int = TEX_SIZE) -> TextureBank:
    """Bakes every texture of :data:`TEXTURE_NAMES` deterministically from ``seed``.

    Args:
        seed: the seed (each texture gets its own child stream, so adding a texture does not
            change the others).
        size: side in texels (a power of two).

    Returns:
        The :class:`TextureBank`.
    """
    if size < 2 or size & (size - 1):
        raise ValueError(f"texture size must be a power of two ≥ 2; got {size}")
    n_levels = int(np.log2(size)) + 1
    offsets = np.zeros(n_levels, dtype=np.int64)
    total = 0
    for lvl in range(n_levels):
        offsets[lvl] = total
        total += (size >> lvl) ** 2
    children = np.random.SeedSequence([int(seed), 0x7E47]).spawn(len(TEXTURE_NAMES))
    mips = np.zeros((len(TEXTURE_NAMES), total), dtype=np.float32)
    for i, (name, child) in enumerate(zip(TEXTURE_NAMES, children, strict=True)):
        tex = _bake(name, np.random.default_rng(child), size)
        for lvl, level in enumerate(build_mips(tex)):
            mips[i, offsets[lvl] : offsets[lvl] + level.size] = level.ravel()
    return TextureBank(TEXTURE_NAMES, mips, offsets, size)
