"""The omotion error hierarchy.

Every error says what was expected, what was found and where (file, line, sample). The CLI turns these
into exit code 1 with the message; anything else is a bug.
"""

from __future__ import annotations


class OmotionError(Exception):
    """Base class of every error omotion raises on purpose."""

    def __init__(
        self, message: str, *, where: str | None = None, expected: str | None = None, found: str | None = None
    ) -> None:
        self.where = where
        self.expected = expected
        self.found = found
        parts = [f"{where}: " if where else "", message]
        if expected is not None:
            parts.append(f"; expected {expected}")
        if found is not None:
            parts.append(f", found {found}")
        super().__init__("".join(parts))


class ConfigError(OmotionError):
    """A configuration file or option is invalid."""


class IngestError(OmotionError):
    """A raw recording could not be read (or, with ``--strict``, needed a repair)."""


class McapFormatError(OmotionError):
    """An MCAP file is not laid out as omotion writes it, or is damaged."""


class OutputExistsError(OmotionError):
    """An output file exists and ``overwrite`` was not given."""


class InputOverwriteError(OmotionError):
    """An output path is one of the command's inputs (same file, link included); refused even with
    ``overwrite``.
    """


class FolderLockedError(OmotionError):
    """An output folder is locked by another running omotion process."""


class CalibrationError(OmotionError):
    """A calibration could not be fitted, or is unusable for this recording."""


class CalibrationGateError(CalibrationError):
    """A fitted calibration failed its quality gate."""


class FusionError(OmotionError):
    """Orientation estimation failed or was given unusable input."""


class ReportError(OmotionError):
    """A report could not be produced."""


class BatchError(OmotionError):
    """A study could not be run."""


class OmotionDeprecationWarning(DeprecationWarning):
    """A deprecated name or option was used (it keeps working for one release); the CLI logs it."""
