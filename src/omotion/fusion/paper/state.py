"""The state of the paper's filter handed from one block to the next: :class:`PaperState`."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np


@dataclass(frozen=True)
class PaperState:
    """The complete state of the paper's filter between two blocks (as VQF's ``PyVQFState``).

    The arrays are those the numba kernels update in place (:func:`_stage1_kernel`,
    :func:`_angle_kernel`); :func:`run_paper_online` works on a copy (:meth:`copy`), so a state
    handed in is never changed.

    Attributes
    ----------
    acc_x : (3,) stage-1 filtered specific force, m/s², sensor frame.
    acc_p : (1,) its error variance (shared by the three axes), (m/s²)².
    gyr_x : (3,) stage-1 filtered angular rate, rad/s, sensor frame.
    gyr_p : (1,) its error variance, (rad/s)².
    X : (3, 3) the three angle filters' states, one row per angle (roll, pitch, yaw), each
        ``[α rad, −ω rad/s, −b rad/s]`` (the paper's sign convention, module docstring).
    P : (3, 3, 3) their posterior covariances.
    Kc : (3, 3, 2) the cached steady-state gains (angle and rate columns) per angle.
    meta : (3, 5) per angle: converged (1/0), the ``dt`` and the measurement-pattern code of the
        cached gain, initialised (1/0), time of consecutive innovation-gate rejections (s).
    last_time_ns : time of the last sample, ns; None before the first block.
    heading : whether the run has a heading (decided by the first block).
    mag_ref : the reference field norm of the field-norm gate, µT (the calibration's, else the
        median norm of the first block); None without a magnetometer.
    """

    acc_x: np.ndarray
    acc_p: np.ndarray
    gyr_x: np.ndarray
    gyr_p: np.ndarray
    X: np.ndarray
    P: np.ndarray
    Kc: np.ndarray
    meta: np.ndarray
    last_time_ns: int | None
    heading: bool
    mag_ref: float | None

    @classmethod
    def new(cls, heading: bool, mag_ref: float | None) -> PaperState:
        """The state before the first sample (the kernels initialise from the first sample)."""
        z = np.zeros
        return cls(
            z(3), z(1), z(3), z(1), z((3, 3)), z((3, 3, 3)), z((3, 3, 2)), z((3, 5)), None, heading, mag_ref
        )

    def copy(self) -> PaperState:
        """A deep copy (fresh arrays for the kernels to update)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return replace(self, **{k: v.copy() for k, v in values.items() if isinstance(v, np.ndarray)})
