"""The thread behind ``SessionWriter.append(wait=False)`` (the streamed ``omotion ingest``): it takes the
checked blocks of samples, cut into chunk-sized pieces, and hands them to the chunk writer in order, so
that the caller reads and parses the next block meanwhile (docs/decisions.md, "Ingest overlap").
"""

from __future__ import annotations

from collections.abc import Callable

from ._topics import Samples

__all__ = ["EMIT_BLOCKS", "Emitter"]

#: Blocks of ``append(wait=False)`` handed to the emitter thread and not yet written, at most: the one
#: it writes and three waiting. A block's samples are ~80 B each (its records, 347 + 100 B, are made
#: a chunk at a time on the compression threads), so four blocks of the streamed ingest (1 MiB of
#: text, ~10,000 samples each) hold ~3 MB.
EMIT_BLOCKS = 4


class Emitter:
    """The thread that hands the chunk-sized pieces of the blocks of ``append(wait=False)`` to the chunk
    writer (whose threads fill and compress them; this one writes them in order): the caller parses
    the next block meanwhile instead of waiting for the compression (the chunk writer keeps at most
    2 × threads chunks in flight, so without this thread the caller waited for all but the last few
    chunks of every block, and the parse and the compression did not overlap).

    ``emit`` is called with each piece, in order, on this thread only. The first error it raises is
    kept (every later piece is dropped) and raised by every later :meth:`put`, :meth:`wait` and
    :meth:`stop`: a writer whose chunk failed never closes into a file missing it.
    """

    def __init__(self, emit: Callable[[Samples], None]) -> None:
        import queue
        import threading

        self._emit = emit
        self._todo: queue.Queue[list[Samples] | None] = queue.Queue(maxsize=EMIT_BLOCKS - 1)
        self._error: BaseException | None = None
        self._cancel = False
        self._thread = threading.Thread(target=self._run, name="omotion-mcap-emit", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            pieces = self._todo.get()
            try:
                if pieces is None:
                    return
                for s in pieces:
                    if self._error is not None or self._cancel:
                        break
                    self._emit(s)
            except BaseException as exc:  # kept for the caller's thread (a failed write, ENOSPC)
                self._error = exc
            finally:
                self._todo.task_done()

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error

    def put(self, pieces: list[Samples]) -> None:
        """Hand one block's pieces over (waits while :data:`EMIT_BLOCKS` blocks are not written)."""
        self._raise()
        self._todo.put(pieces)

    def wait(self) -> None:
        """Return once every piece handed over is written; raise the thread's error."""
        self._todo.join()
        self._raise()

    def stop(self, *, cancel: bool = False) -> None:
        """End the thread (``cancel``: drop what is not written yet, and any error)."""
        self._cancel = self._cancel or cancel
        self._todo.put(None)
        self._thread.join()
        if not cancel:
            self._raise()
