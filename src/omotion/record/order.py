"""Sample order online: the raw reader's rules for duplicate, backwards and out-of-sequence times,
applied to a stream with two rows of look-ahead, and the recorder's restart rule.

The raw reader (``omotion.ingest.raw``) drops a lone row later than the two rows after it
(``time_jump``: ``t[i] > t[i+2] > t[i+1] > t[i-1]``), then every row not after the running maximum
(``duplicate_time``, ``backwards_time``). :class:`Sequencer` decides each row once its two
successors are known (all rows at the end of a segment), so the recorded samples are the ones
``omotion ingest`` keeps from the journal. A step back of more than ``restart_ns`` is not a bad
row but a device restart (its counter reset): the segment ends before that row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Sequencer", "Decision", "RESTART_STEP_S"]

#: A time step back of more than this is a device restart (a new segment), not a bad row.
RESTART_STEP_S = 1.0


@dataclass(frozen=True)
class Decision:
    """What to do with the first ``n`` rows of a block: ``keep`` (n,) and why others go.

    ``restart``: row ``n`` (when < len) steps back by more than the restart step: a new segment
    starts there.
    """

    n: int
    keep: np.ndarray
    spike: np.ndarray
    dup: np.ndarray
    back: np.ndarray
    restart: bool


class Sequencer:
    """Running state across blocks: the last decided row's time and the running maximum."""

    def __init__(self, restart_ns: int = int(RESTART_STEP_S * 1e9)) -> None:
        self.restart_ns = restart_ns
        self.prev: int | None = None  # time of the last decided row (kept or not)
        self.run_max: int | None = None

    def decide(self, t: np.ndarray, *, final: bool) -> Decision:
        """Decide rows of ``t`` (N,) int64 (the rows after the last decided one); does not change state."""
        t = np.asarray(t, dtype=np.int64)
        n_all = len(t)
        m = n_all if final else max(0, n_all - 2)
        spike = np.zeros(m, dtype=bool)
        for i in np.flatnonzero(np.diff(t[: m + 1]) < 0) if m else ():
            if i >= m or i + 1 >= n_all:
                continue
            before = t[i - 1] if i > 0 else self.prev
            before_ok = before is None or before < t[i + 1]
            after_ok = i + 2 < n_all and t[i + 1] < t[i + 2] < t[i]
            spike[i] = before_ok and after_ok
        dup = np.zeros(m, dtype=bool)
        back = np.zeros(m, dtype=bool)
        run = self.run_max
        restart = False
        for i in range(m):
            if spike[i]:
                continue
            ti = int(t[i])
            if run is not None and ti <= run:
                if ti < run - self.restart_ns:
                    m = i
                    restart = True
                    break
                if ti == run:
                    dup[i] = True
                else:
                    back[i] = True
                continue
            run = ti
        spike, dup, back = spike[:m], dup[:m], back[:m]
        return Decision(m, ~(spike | dup | back), spike, dup, back, restart)

    def commit(self, t: np.ndarray, d: Decision) -> None:
        """Advance the state past the decided rows ``t[:d.n]``."""
        if d.n == 0:
            return
        t = np.asarray(t[: d.n], dtype=np.int64)
        self.prev = int(t[-1])
        kept = t[d.keep]
        if len(kept):
            self.run_max = int(kept.max()) if self.run_max is None else max(self.run_max, int(kept.max()))
