"""Smooth curves the motion generator is made of: gait phase curves, keyframes, slow noise.

Everything here is plain numpy on 1D arrays of frames; angles in radians, times in seconds,
gait phases in cycles (1.0 = one full stride: left foot strike to left foot strike).
"""

from __future__ import annotations

import numpy as np


def stance_swing(phase: np.ndarray, duty: float, start, end) -> np.ndarray:
    """A joint angle that moves linearly through stance and returns smoothly in swing.

    During stance (phase in [0, duty)) the value goes linearly from ``start`` to ``end`` --
    a constant angular rate, so the body rolls over the planted foot at a steady speed.
    During swing it returns from ``end`` to ``start`` along a cubic Hermite curve whose end
    slopes equal the stance slope, so the curve is C1 over the whole cycle.

    Args:
        phase: (T,) gait phase [cycles]; only its fractional part matters.
        duty: fraction of the cycle in stance, in (0, 1).
        start, end: scalars or (T,) arrays: the value at foot strike and at toe-off.
    """
    p = np.mod(phase, 1.0)
    slope = (np.asarray(end) - np.asarray(start)) / duty  # per cycle
    stance = start + slope * p
    length = 1.0 - duty
    s = np.clip((p - duty) / length, 0.0, 1.0)
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    swing = h00 * end + h01 * start + (h10 + h11) * length * slope
    return np.where(p < duty, stance, swing)


def swing_return(phase: np.ndarray, duty: float, leave, leave_slope, arrive, arrive_slope) -> np.ndarray:
    """(T,) cubic Hermite over the swing part of the cycle (phase in [duty, 1)), NaN in stance.

    Goes from ``leave`` (slope ``leave_slope`` per cycle) at toe-off to ``arrive`` (slope
    ``arrive_slope``) at the next foot strike, so it joins any stance curve C1.
    """
    p = np.mod(phase, 1.0)
    length = 1.0 - duty
    s = np.clip((p - duty) / length, 0.0, 1.0)
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    curve = h00 * leave + h01 * arrive + (h10 * leave_slope + h11 * arrive_slope) * length
    return np.where(p >= duty, curve, np.nan)


def bump(phase: np.ndarray, center: float, width: float) -> np.ndarray:
    """(T,) periodic Gaussian bump over the gait cycle, 1 at ``center`` [cycles]."""
    d = np.mod(np.mod(phase, 1.0) - center + 0.5, 1.0) - 0.5
    return np.exp(-0.5 * (d / width) ** 2)


def cosine_keys(x: np.ndarray, keys_x, keys_y) -> np.ndarray:
    """Interpolate keyframes with half-cosine easing (zero slope at every key).

    Args:
        x: (T,) query points (times or phases), clamped to the first and last key.
        keys_x: (K,) increasing key positions.
        keys_y: (K,) or (K, C) key values.

    Returns:
        (T,) or (T, C) values.
    """
    keys_x = np.asarray(keys_x, dtype=np.float64)
    keys_y = np.asarray(keys_y, dtype=np.float64)
    xq = np.clip(x, keys_x[0], keys_x[-1])
    i = np.clip(np.searchsorted(keys_x, xq, side="right") - 1, 0, len(keys_x) - 2)
    span = np.maximum(keys_x[i + 1] - keys_x[i], 1e-12)
    w = 0.5 - 0.5 * np.cos(np.pi * (xq - keys_x[i]) / span)
    if keys_y.ndim == 2:
        w = w[:, None]
    return keys_y[i] * (1 - w) + keys_y[i + 1] * w


def periodic_keys(phase: np.ndarray, keys_x, keys_y) -> np.ndarray:
    """Like ``cosine_keys`` over one gait cycle; keys must start at 0 and end at 1 (same value)."""
    return cosine_keys(np.mod(phase, 1.0), keys_x, keys_y)


def slow_noise(rng: np.random.Generator, num_frames: int, fps: float, period: float, terms: int = 4) -> np.ndarray:
    """(T,) smooth zero-mean noise of unit standard deviation with features about ``period`` s long.

    A sum of a few sinusoids of random frequency and phase: smooth at every frame and
    deterministic given ``rng``, unlike filtered white noise it needs no edge handling.
    """
    t = np.arange(num_frames) / fps
    freqs = rng.uniform(0.5, 1.5, terms) / period
    phases = rng.uniform(0.0, 2 * np.pi, terms)
    amps = rng.normal(size=terms)
    signal = (amps[:, None] * np.sin(2 * np.pi * freqs[:, None] * t + phases[:, None])).sum(0)
    return signal / np.sqrt(0.5 * (amps**2).sum() + 1e-12)


def raised_cosine_pulse(t: np.ndarray, start: float, duration: float) -> np.ndarray:
    """(T,) rate profile 1 - cos over [start, start + duration], zero elsewhere; integrates to ``duration``."""
    inside = (t >= start) & (t < start + duration)
    return np.where(inside, 1.0 - np.cos(2 * np.pi * (t - start) / duration), 0.0)


def smooth_envelope(t: np.ndarray, switch_times, values, ramp: float) -> np.ndarray:
    """(T,) piecewise-constant levels joined by half-cosine ramps of ``ramp`` seconds.

    ``values[k]`` holds from ``switch_times[k]`` (the first from -inf) until the next switch.
    """
    out = np.full(t.shape, float(values[0]))
    for k in range(1, len(values)):
        w = np.clip((t - switch_times[k]) / ramp, 0.0, 1.0)
        w = 0.5 - 0.5 * np.cos(np.pi * w)
        out = out * (1 - w) + values[k] * w
    return out
