"""Anatomical and joint angles: segment frames from a calibration, joint angles from two sensors.

A clinician reads *knee flexion 0–92°*, *shank inclination*, *trunk flexion*, not a sensor's roll.
This package turns sensor orientations (:class:`~omotion.records.Orientation`, from
:func:`omotion.fusion.fuse`) into those, given how each sensor sits on its body segment. It reads
recordings and orientations only: no files, no plotting (the CLI ``--joint`` option, the
``/joint/<name>/angles`` topic and the report section build on it).

Conventions (declared once, here)
---------------------------------

* **Segment frames** (ISB, Wu et al. 2002), right-handed on both sides: ``x`` anterior, ``y``
  superior along the segment's long axis (towards the proximal joint), ``z`` to the subject's right
  (lateral on a right limb, medial on a left one). A segment's orientation is the quaternion
  segment → ENU (wxyz, :mod:`omotion.conventions`): ``Q_segment = q_sensor ⊗ m`` with ``m`` the
  mounting, segment → sensor (:class:`SegmentCalibration`).
* **Zero** is the calibration pose: standing straight, arms hanging (each segment's ``y`` vertical).
* **Joint angles** (Grood & Suntay 1983; ISB): ``e1 = z`` of the proximal segment, ``e3 = y`` of the
  distal one, floating ``e2 = e3 × e1``. Columns (:data:`ANGLE_NAMES`): flexion(+)/extension,
  adduction(+)/abduction (varus +), internal(+)/external rotation, degrees, with their 1σ. The knee's
  flexion is the shank's distal end moving back, the elbow's the forearm moving forward
  (:data:`JOINTS`). The same numbers on a left and a right limb mean the same clinically.
* **Single-segment angles** (:data:`SEGMENT_CONVENTIONS`), from one sensor and gravity only (no
  magnetometer needed):

  ========== =========================================== ==========================================
  segment    sagittal (+)                                frontal (+)
  ========== =========================================== ==========================================
  thigh      thigh inclination: knee forward of the hip  top tilted to the right
  shank      shank inclination: knee forward of ankle    top tilted to the right
  trunk      trunk flexion: leaning forward              lateral flexion to the right
  upper_arm  elevation: elbow forward                    top tilted to the right
  forearm    inclination: hand forward                   top tilted to the right
  ========== =========================================== ==========================================

Calibration protocol: ≥ 3 s standing still, then ≥ 5 flexion–extension swings that also move the
proximal segment (knee lifts; for the elbow, arm swings): the long axes from gravity in the pose, the
joint axis from the two gyroscopes (Seel et al. 2014), signs from the direction of the motion
(:mod:`omotion.anatomy.segment`). Without a magnetometer (``no_mag``) the two segments' relative
heading comes from the hinge itself (:func:`hinge_heading_correction`).

Public API::

    calibrate_joint(proximal, distal, *, joint="knee", side="right", still_s=None, swings_s=None,
                    params=None, strict=True) -> JointCalibration      # to_dict / from_dict
    joint_angles(proximal_orientation, distal_orientation, calibration, *, no_mag=False,
                 params=None) -> JointAngles                          # angles_deg, sigma_deg (N, 3)
    grood_suntay(q_proximal, q_distal, *, side, flexion_sign) -> (N, 3) rad      # fast
    grood_suntay_reference(...)                                                  # slow, the definition
    hinge_heading_correction(q_proximal, q_distal, time_ns, params) -> (delta, sigma) rad
    estimate_joint_axis(gyr1, gyr2) -> AxisFit
    calibrate_segment(recording, segment, ...) -> SegmentCalibration             # one sensor
    segment_angles(orientation, segment_calibration) -> SegmentAngles            # sagittal, frontal

Typical use (two recordings on one clock, each with its own sensor calibration)::

    from omotion.anatomy import calibrate_joint, joint_angles
    from omotion.fusion import fuse
    cal = calibrate_joint(thigh, shank, joint="knee", side="left")    # refuses with reasons
    knee = joint_angles(fuse(thigh, thigh_calibration), fuse(shank, shank_calibration), cal)
    knee.angles_deg[:, 0], knee.sigma_deg[:, 0]                       # flexion and its 1σ, degrees
    cal.to_dict()                                                     # for calibration.json

    no_mag = joint_angles(fuse(thigh_6d), fuse(shank_6d), cal, no_mag=True)   # mag=None recordings
"""

from .inclination import (
    SEGMENT_CONVENTIONS,
    SegmentAngles,
    SegmentConvention,
    calibrate_segment,
    segment_angles,
)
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

__all__ = [
    "ANGLE_NAMES",
    "JOINTS",
    "SEGMENT_CONVENTIONS",
    "AxisFit",
    "JointAngleParams",
    "JointAngles",
    "JointCalibration",
    "JointSpec",
    "SegmentAngles",
    "SegmentCalibration",
    "SegmentCalibrationParams",
    "SegmentConvention",
    "calibrate_joint",
    "calibrate_segment",
    "estimate_joint_axis",
    "find_still",
    "grood_suntay",
    "grood_suntay_reference",
    "hinge_heading_correction",
    "joint_angles",
    "segment_angles",
    "segment_frame",
    "segment_orientation",
]
