"""Quality metrics of a magnetometer calibration (all vectorised numpy)."""

from __future__ import annotations

import numpy as np


def norm3(v: np.ndarray) -> np.ndarray:
    """Row norms of an (N, 3) array (faster than ``np.linalg.norm(v, axis=1)``)."""
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def sphere_coverage_pct(directions: np.ndarray, bands: int = 8, min_count: int = 1) -> float:
    """Percentage of equal-area bins of the unit sphere hit by ``directions``.

    The sphere is cut into ``bands`` bands of equal height in ``z`` (equal height means equal area,
    Archimedes) and each band into ``2·bands`` equal sectors of azimuth, so every bin has the area
    ``4π / (2·bands²)``.

    Parameters
    ----------
    directions
        (N, 3) vectors (any length > 0; normalised here), e.g. calibrated field directions, sensor frame.
    bands
        Number of z bands.
    min_count
        A bin counts as covered with at least this many samples.

    Returns
    -------
    float
        Coverage in % (0–100).
    """
    d = np.asarray(directions, dtype=float)
    if d.size == 0:
        return 0.0
    n = norm3(d)
    ok = np.isfinite(n) & (n > 0)
    if not ok.all():
        d, n = d[ok], n[ok]
    if len(n) == 0:
        return 0.0
    sectors = 2 * bands
    zb = ((d[:, 2] / n + 1.0) * (0.5 * bands)).astype(np.intp)
    np.clip(zb, 0, bands - 1, out=zb)
    ab = ((np.arctan2(d[:, 1], d[:, 0]) + np.pi) * (sectors / (2 * np.pi))).astype(np.intp)
    np.clip(ab, 0, sectors - 1, out=ab)
    if min_count <= 1:
        hit = np.zeros(bands * sectors, dtype=bool)
        hit[zb * sectors + ab] = True
        return float(100.0 * np.count_nonzero(hit) / hit.size)
    counts = np.bincount(zb * sectors + ab, minlength=bands * sectors)
    return float(100.0 * np.count_nonzero(counts >= min_count) / counts.size)


def dip_angles_deg(mag: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """Magnetic dip (inclination) per sample, degrees, positive when the field points below horizontal.

    Parameters
    ----------
    mag
        (N, 3) calibrated field, µT, sensor frame.
    acc
        (N, 3) specific force, m/s², sensor frame (at rest it points up).

    Returns
    -------
    numpy.ndarray
        (N,) ``asin(−M·a / (|M||a|))`` in degrees.
    """
    m = np.asarray(mag, dtype=float)
    a = np.asarray(acc, dtype=float)
    c = -np.einsum("ij,ij->i", m, a) / (norm3(m) * norm3(a))
    return np.rad2deg(np.arcsin(np.clip(c, -1.0, 1.0)))
