"""The sensor's sample delay: the estimate at a timestamp advanced by the delay of the IMU's samples
behind it (:func:`advance`).

A MEMS IMU low-pass filters its signals before it samples them (group delay of a few ms), so the
rate and specific force stamped ``t`` describe the motion at about ``t − τ``. An offline filter can
give the orientation *at* ``t``: integrate the gyroscope on by ``τ`` with the next sample's rate,
``q(t) = q̂(t − τ) ⊗ exp((ω_{k+1} − b) τ)``. Measured on the 14 shared BROAD trials (the smoother's
estimate compared with the optical truth, shifted by 0-1.5 samples of 3.5 ms): the best shift is
0.5-1.0 sample on every trial, 0.75 (2.6 ms) on 11 of 14; see ``docs/decisions.md`` ("Magnetic
disturbance rejection and the user's path accuracy").
"""

from __future__ import annotations

import numpy as np

from ...conventions import quat_from_rotvec, quat_mul, quat_normalize
from ...errors import ConfigError

BLOCK = 1 << 18  # samples per block: bounded temporaries on day-long recordings


def device_sample_delay_s(device: str | None) -> float | None:
    """The measured sample delay (s) of the recording's device, from the device profiles.

    Every profile of the config folder (``configs/devices/*.toml``, :mod:`omotion.ingest.profiles`)
    may carry a ``[sample_delay]`` table: ``devices`` (parts of a device name, case-insensitive) and
    ``delay_s``. ``device`` (``SessionInfo.device``) gets the delay of the profiles whose ``devices``
    it contains: BROAD's IMU ("myon aktos-t", ``myon-aktos-t.toml``) 2.6 ms. None when no profile
    names it or its profile has no ``delay_s`` (the O-Motion's has not been measured against a
    reference); a site adds its own device with a profile of its own.

    Raises
    ------
    ConfigError
        Two profiles name the device with different delays (which to apply is not for the code to
        guess).
    """
    from ...ingest.profiles import available_profiles, load_profile

    name = (device or "").lower()
    if not name:
        return None
    found: list[tuple[str, str, float | None]] = []
    for prof in available_profiles():
        p = load_profile(prof)
        found += [(p.name, k, p.sample_delay_s) for k in p.sample_delay_devices if k.lower() in name]
    if len({f[2] for f in found}) > 1:
        raise ConfigError(
            "device profiles disagree on the sample delay",
            where=f"device {device!r}",
            expected="one [sample_delay] delay_s for a device",
            found=", ".join(f"{p} ({k!r}): {d if d is not None else 'not measured'}" for p, k, d in found),
        )
    return found[0][2] if found else None


def delay_for(params_delay_s: float, inputs_delay_s: float | None) -> float:
    """The delay applied: the parameter when it is set (>= 0), else the device's (0 when unknown)."""
    if params_delay_s >= 0:
        return float(params_delay_s)
    return 0.0 if inputs_delay_s is None else float(inputs_delay_s)


def advance(
    q: np.ndarray, gyr: np.ndarray, bias_rad_s: np.ndarray, delay_s: float, lo: int = 0
) -> np.ndarray:
    """``q`` (M, 4) wxyz, the samples ``lo .. lo + M - 1`` of a recording, advanced in place by
    ``delay_s`` with the next sample's bias-corrected rate (``gyr`` (N, 3) rad/s, the recording's;
    ``bias_rad_s`` (3,)); the recording's last sample uses its own rate. Returns ``q``. Per sample:
    any cut of the recording gives the same values. ``delay_s`` = 0 leaves ``q`` untouched (bit for bit).
    """
    if delay_s == 0.0:
        return q
    n = len(gyr)
    b = np.asarray(bias_rad_s, dtype=float)
    for a in range(0, len(q), BLOCK):
        m = min(len(q), a + BLOCK) - a
        k = lo + a  # this part's first sample in the recording
        w = np.empty((m, 3))
        top = min(k + m + 1, n)
        w[: top - k - 1] = gyr[k + 1 : top]
        if top - k - 1 < m:  # the last sample of the recording
            w[-1] = gyr[n - 1]
        w -= b
        q[a : a + m] = quat_normalize(quat_mul(q[a : a + m], quat_from_rotvec(w * delay_s)))
    return q
