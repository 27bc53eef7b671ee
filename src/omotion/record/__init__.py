"""``omotion record``: live logging from the device into crash-safe MCAP (issue 11).

One concern per module: :mod:`~omotion.record.sources` (serial / pyserial URL / TCP / UDP, reconnect),
:mod:`~omotion.record.stream` (lines, header, decoding with the raw reader's functions),
:mod:`~omotion.record.order` (duplicate / backwards / out-of-sequence rows, restarts),
:mod:`~omotion.record.clock` (counter unwrap, host-time fit), :mod:`~omotion.record.journal` (the raw
journal), :mod:`~omotion.record.recorder` (the loop), :mod:`~omotion.record.recover` (finishing a
dead recording's files), :mod:`~omotion.record.emulator` (a device emulator for tests and demos).
"""

from __future__ import annotations

__all__ = ["Recorder", "RecordOptions", "RecordSummary", "record"]


def __getattr__(name: str):
    if name in __all__:
        from . import recorder

        return getattr(recorder, name)
    raise AttributeError(f"module 'omotion.record' has no attribute {name!r}")
