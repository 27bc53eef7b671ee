"""Resident memory of one mapping, read from /proc/self/smaps (for the spill tests)."""

from __future__ import annotations


def resident_kb(addr: int) -> int:
    """Resident kB (``Rss``) of the mapping of this process that holds address ``addr`` (``mincore``
    would report the page cache, which keeps a released file's pages).
    """
    rss, inside = 0, False
    with open("/proc/self/smaps") as fh:
        for line in fh:
            head = line.split()[0]
            if "-" in head and not head.endswith(":"):
                lo, hi = (int(x, 16) for x in head.split("-"))
                inside = lo <= addr < hi
            elif inside and head == "Rss:":
                rss = int(line.split()[1])
    return rss
