"""Anatomical and joint angles (placeholder docstring, rewritten below)."""

from .joint import (
    ANGLE_NAMES,
    JointAngleParams,
    JointAngles,
    grood_suntay,
    grood_suntay_reference,
    hinge_heading_correction,
    joint_angles,
    segment_orientation,
)
from .segment import (
    JOINTS,
    AxisFit,
    JointCalibration,
    JointSpec,
    SegmentCalibration,
    SegmentCalibrationParams,
    calibrate_joint,
    estimate_joint_axis,
    find_still,
    segment_frame,
)
