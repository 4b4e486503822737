"""sRGB <-> linear conversions (IEC 61966-2-1) shared by the loader, the baker and tests."""

from __future__ import annotations

import numpy as np


def _float(c) -> np.ndarray:
    """float32 arrays stay float32 (big images); anything else becomes float64."""
    c = np.asarray(c)
    return c if c.dtype == np.float32 else c.astype(np.float64)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] -> linear (IEC 61966-2-1)."""
    c = _float(c)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(c.dtype)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear values in [0, 1] -> sRGB encoding (IEC 61966-2-1)."""
    c = np.clip(_float(c), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055).astype(c.dtype)
