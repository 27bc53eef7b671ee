"""The names of the orientation flags: the keys of :attr:`omotion.records.Orientation.flags`.

Every filter writes its per-sample boolean flags under these names and every reader (the reports'
quality flags, the fused MCAP topics, the tests) looks them up by them, so a flag is spelled once.
The fused MCAP file stores the names of a filter's flags in its own metadata (``flag_names``) with one
bit each, so a reader of an older file still finds them by name.

Defined here, in the fusion stage, because the filters are what give each flag its meaning (the
docstring of the filter that sets it says when); the module imports nothing, so the report and MCAP
code that reads the flags gets the names without importing a filter or numba.
"""

from __future__ import annotations

#: the accelerometer was not used for the tilt (|a| too far from g, or its direction rejected)
FLAG_ACC_REJECTED = "acc_rejected"
#: the magnetometer was not used for the heading (field norm or dip away from the reference)
FLAG_MAG_DISTURBED = "mag_disturbed"
#: the sample is at rest (the filter's own rest detector)
FLAG_REST = "rest"
#: |pitch| of the Euler output above ``conventions.EULER_SINGULAR_PITCH_DEG``: roll/yaw split not meaningful
FLAG_EULER_SINGULAR = "euler_singular"
#: the paper's filter coasted: |predicted pitch| above ``singular_pitch_deg`` (no roll/yaw measurement)
FLAG_SINGULAR_ZONE = "singular_zone"
#: the paper's filter rejected an angle measurement by its innovation gate
FLAG_INNOVATION_REJECTED = "innovation_rejected"
#: the e-compass held the last magnetometer sample (no field sample at this time)
FLAG_MAG_HELD = "mag_held"

#: every flag name above, in a fixed order
ALL_FLAGS = (
    FLAG_ACC_REJECTED,
    FLAG_MAG_DISTURBED,
    FLAG_REST,
    FLAG_EULER_SINGULAR,
    FLAG_SINGULAR_ZONE,
    FLAG_INNOVATION_REJECTED,
    FLAG_MAG_HELD,
)

__all__ = [
    "ALL_FLAGS",
    "FLAG_ACC_REJECTED",
    "FLAG_EULER_SINGULAR",
    "FLAG_INNOVATION_REJECTED",
    "FLAG_MAG_DISTURBED",
    "FLAG_MAG_HELD",
    "FLAG_REST",
    "FLAG_SINGULAR_ZONE",
]
