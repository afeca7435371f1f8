"""Text event files (``t x y p`` a line, or a header row), decoded by eventcv. They state neither
their sensor size nor their time unit, so both must be given."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from .errors import PASS_SENSOR_SIZE, PASS_TIME_UNIT, RecordingError, SensorSizeError
from .eventcv_source import EventcvSource
from .headers import SensorSize


def open_text(path: Path, sensor_size: Optional[SensorSize], time_unit: Optional[str]) -> EventcvSource:
    if sensor_size is None:
        raise SensorSizeError(path, f"text event files state no sensor size; {PASS_SENSOR_SIZE}")
    if time_unit is None:
        raise RecordingError(path, f"text event files state no time unit, and guessing it from the values can be wrong by 1000x; "
                                   f"{PASS_TIME_UNIT}")
    return EventcvSource(path, "text", None, time_unit=time_unit)
