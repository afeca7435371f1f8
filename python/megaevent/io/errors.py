"""Errors of the recording readers. Each names the file it is about."""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

PathLike = Union[str, Path]

#: The remedies messages name, in the library's words (``megaevent frames`` words them as its options).
PASS_SENSOR_SIZE = "pass sensor_size=(width, height)"
PASS_TIME_UNIT = "pass time_unit='s', 'ms', 'us' or 'ns'"


class RecordingError(ValueError):
    """A recording that cannot be read as asked; the message names the file."""

    def __init__(self, path: Optional[PathLike], message: str) -> None:
        self.path = None if path is None else Path(path)
        super().__init__(f"{self.path}: {message}" if self.path is not None else message)


class SensorSizeError(RecordingError):
    """The sensor size is unknown (the header states none and none was given) or contradicts the header."""


class TruncatedFileError(RecordingError):
    """The file ends in the middle of a record, packet or header."""


class UnsortedEventsError(RecordingError):
    """Timestamps go backwards; windows of such a stream would silently lose events."""


class MissingCodecError(RecordingError):
    """An HDF5 dataset is compressed with a filter this HDF5 library does not have."""


class UnsupportedFormatError(RecordingError):
    """A file whose format (or message type, or encoding) no reader here handles."""
