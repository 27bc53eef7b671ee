r"""Strings made safe for display: one helper for every output (HTML, PDF, CSV, figure labels).

A header string (subject, session, device, ...) comes from the input file. A bidirectional control
character in it reorders what a reader sees (``fw\u202egnp.exe`` shows as "fwexe.png"), and an invisible
one (a zero-width space, a soft hyphen, a control character) makes two different strings look alike.
:func:`display_safe` shows each such character as ``<U+XXXX>``: the text is kept (nothing is removed,
two different strings stay different on the page) and what was hidden becomes visible.

Escaped: every character of Unicode categories Cc (controls, tab and newline included), Cf (format:
the bidi embeddings/overrides/isolates U+202A-U+202E and U+2066-U+2069, the marks U+200E/U+200F/U+061C,
zero-width characters, U+FEFF, the soft hyphen), Zl/Zp (line/paragraph separators), Cs (surrogates),
Co (private use) and Cn (unassigned), and the letters and spaces that render as blanks (Hangul fillers,
U+2800 Braille blank, U+180E). HTML escaping stays the template engine's job.
"""

from __future__ import annotations

import re
import unicodedata
from collections.abc import Mapping
from typing import Any

__all__ = ["display_safe", "display_safe_all", "shorten"]

_ESCAPED_CATEGORIES = frozenset({"Cc", "Cf", "Zl", "Zp", "Cs", "Co", "Cn"})
#: Letters or symbols that draw nothing (used to fake blank or look-alike names).
_BLANK_LOOKING = frozenset({0x115F, 0x1160, 0x3164, 0xFFA0, 0x2800, 0x180E, 0x17B4, 0x17B5})
# a fast test: plain printable ASCII (and common Latin/Turkish letters) needs no look at each character
_PLAIN = re.compile(r"[ -~\u00a0-\u00ac\u00ae-\u024f°µ±·×÷σΩ–—‘’“”…•→←≤≥√∞≈]*")


def _escape(ch: str) -> bool:
    return ord(ch) in _BLANK_LOOKING or unicodedata.category(ch) in _ESCAPED_CATEGORIES


def display_safe(text: Any) -> Any:
    r"""``text`` with every bidi control, invisible and control character shown as ``<U+XXXX>``.

    Non-strings are returned unchanged. ``display_safe("fw\u202egnp.exe") == "fw<U+202E>gnp.exe"``.
    """
    if not isinstance(text, str) or _PLAIN.fullmatch(text):
        return text
    return "".join(f"<U+{ord(c):04X}>" if _escape(c) else c for c in text)


#: First characters that make a spreadsheet (Excel, LibreOffice, Google Sheets) read a CSV cell as a
#: formula (OWASP "CSV injection"): ``=HYPERLINK(...)`` in a subject name would run on opening.
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def spreadsheet_safe(text: Any) -> Any:
    """:func:`display_safe` of a CSV text cell, with a leading ``'`` where the cell would otherwise
    start a formula (``=``, ``+``, ``-``, ``@``, tab, CR); a number written as text ("-1.5") is left
    alone. Non-strings are returned unchanged. ``spreadsheet_safe("=1+1") == "'=1+1"``.
    """
    text = display_safe(text)
    if not isinstance(text, str) or not text.startswith(_FORMULA_START):
        return text
    try:
        float(text)
    except ValueError:
        return "'" + text
    return text


def display_safe_all(value: Any) -> Any:
    """:func:`display_safe` on every string inside dicts, lists and tuples (keys included); other
    values (numbers, markup objects that are not ``str``) unchanged.
    """
    if isinstance(value, str):
        # markupsafe.Markup is a str: figures are rendered markup, not user text
        return value if hasattr(value, "__html__") else display_safe(value)
    if isinstance(value, Mapping):
        return {display_safe_all(k): display_safe_all(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(display_safe_all(v) for v in value)
    return value


def shorten(text: str, max_len: int) -> str:
    """``text`` cut to ``max_len`` characters with the cut marked by "…" (never a silent cut)."""
    return text if len(text) <= max_len else text[: max(max_len - 1, 0)] + "…"
