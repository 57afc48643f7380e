"""Band-limited texture: lattice noise, octave noise and box-filtered stripes, bands and discs.

Everything here is a function of surface coordinates and the pixel footprint there, so both
views see the same texture at the same world point and far surfaces do not alias.
"""

from __future__ import annotations

import numpy as np


def _hash01(ix, iy, seed: int):
    """A repeatable pseudo-random value in [0, 1) per integer lattice point."""
    h = ix.astype(np.uint32) * np.uint32(0x8DA6B343)
    h ^= iy.astype(np.uint32) * np.uint32(0xD8163841)
    h ^= np.uint32(seed & 0xFFFFFFFF)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x2C1B3C6D)
    h ^= h >> np.uint32(12)
    h *= np.uint32(0x297A2D39)
    h ^= h >> np.uint32(15)
    return h.astype(np.float64) * (1.0 / 2**32)


def _value_noise(s, t, seed: int):
    """Smoothly interpolated lattice noise in [0, 1) with unit lattice spacing."""
    i, j = np.floor(s), np.floor(t)
    fs, ft = s - i, t - j
    fs, ft = fs * fs * (3 - 2 * fs), ft * ft * (3 - 2 * ft)
    i, j = i.astype(np.int64), j.astype(np.int64)
    top = _hash01(i, j, seed) * (1 - fs) + _hash01(i + 1, j, seed) * fs
    bottom = _hash01(i, j + 1, seed) * (1 - fs) + _hash01(i + 1, j + 1, seed) * fs
    return top * (1 - ft) + bottom * ft


# An octave of noise fades out between these wavelengths, in pixel footprints (Nyquist is 2).
FADE_START, FADE_END = 2.0, 3.0


def band_limited_noise(s, t, footprint, seed: int, wavelength: float, octaves: int = 7,
                       gain: float = 1.0):
    """Octave noise at surface coordinates (s, t) in metres; std about 0.35, within [-3, 3].

    Octave k has wavelength `wavelength / 2**k` and amplitude `gain**k`; it fades out as its
    wavelength drops from FADE_END to FADE_START pixel footprints, so far surfaces lose their
    fine detail instead of aliasing (the way a mip-mapped texture does). The sum is scaled by
    the octaves' root-sum-square amplitude, so fine detail keeps its contrast near the camera.
    """
    total = np.zeros(np.shape(s))
    norm = 0.0
    amplitude = 1.0
    for octave in range(octaves):
        lam = wavelength / 2.0**octave
        weight = np.clip((lam / footprint - FADE_START) / (FADE_END - FADE_START), 0.0, 1.0)
        norm += amplitude**2
        active = weight > 0
        if active.any():
            noise = _value_noise(s[active] / lam, t[active] / lam, seed + 7919 * octave)
            total[active] += amplitude * weight[active] * (2.0 * noise - 1.0)
        amplitude *= gain
    return total / np.sqrt(norm)


def _square_wave_integral(x, period, duty):
    """Integral from 0 to x of the indicator of (x mod period) < duty * period."""
    n = np.floor(x / period)
    return n * duty * period + np.minimum(x - n * period, duty * period)


def filtered_square_wave(x, period, duty, footprint):
    """Box filter of width `footprint` over a square wave: share of the footprint that is 'on'."""
    w = np.maximum(footprint, 1e-6)
    return (_square_wave_integral(x + w / 2, period, duty) - _square_wave_integral(x - w / 2, period, duty)) / w


def filtered_band(x, low, high, footprint):
    """Share of a footprint-wide box around x that lies inside [low, high]."""
    w = np.maximum(footprint, 1e-6)
    return (np.clip(x + w / 2, low, high) - np.clip(x - w / 2, low, high)) / w


def filtered_disc(a, b, ca, cb, radius, footprint):
    """Antialiased coverage of a disc of `radius` around (ca, cb)."""
    distance = np.hypot(a - ca, b - cb)
    return np.clip((radius - distance) / np.maximum(footprint, 1e-6) + 0.5, 0.0, 1.0)
