"""The session simulator: seeded O-Motion sessions with known truth (``omotion simulate``).

It reads no input, so it is not a pipeline stage: the stages (``ingest``, ``calibration``, ``fusion``,
``reports``) never import it (``tests/simulation/test_layout.py`` checks); the tests, the benches
(:mod:`omotion.evaluation`) and ``omotion simulate`` do. It writes raw exports through the ingest
stage's writer (:func:`omotion.ingest.write_raw`) and the truth sidecar through
:mod:`omotion.ingest.truth`, which owns that format.

Modules, one concern each:

* :mod:`~omotion.simulation.motions` — truth trajectories (orientation and linear acceleration versus
  time) of every named motion, and the paper's protocol schedule;
* :mod:`~omotion.simulation.sensor` — the sensor error model (:class:`SensorModel`) and magnetic
  disturbance episodes;
* :mod:`~omotion.simulation.session` — :func:`simulate` (truth → what the sensor measures → a
  :class:`~omotion.records.Recording`), the raw-export variants and the command-line sensor option;
* :mod:`~omotion.simulation.chain` — a thigh and a shank sensor on a hinge-knee leg with known
  mountings and knee angles (:func:`~omotion.simulation.chain.simulate_chain`, for
  :mod:`omotion.anatomy`).

Public API::

    simulate(motion, *, duration_s=None, sample_rate_hz=100.0, seed=0, sensor=None, ...) -> Recording
    MOTIONS: dict[str, str]                 # motion name -> description
    VARIANT_SPECS / VARIANTS                # raw-export variants (RawVariant keyword args / objects)
    SensorModel, MagDisturbance, sensor_from_option(value) -> SensorModel
    paper_protocol_schedule(duration_s=None, ...) -> list[ScheduleSegment]
    disturbance_mask(recording, *, margin_s=0.0) -> (N,) bool
    save_truth / load_truth / load_truth_arrays / truth_path   # from omotion.ingest.truth
"""

from __future__ import annotations

from typing import Any

from . import session as _session
from .session import *  # noqa: F403  (the names of session.__all__: one list, kept there)

# and VARIANTS, which the session module builds on first use
__all__ = ["VARIANTS", *_session.__all__]  # noqa: F405  (VARIANTS: the __getattr__ below)


def __getattr__(name: str) -> Any:
    # VARIANTS is built on first use from the raw writer's RawVariant (see omotion.simulation.session)
    if name == "VARIANTS":
        return _session.VARIANTS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
