"""Prophesee RAW EVT 3.0 (NYC-Event-VPR's format, the EVK4's), decoded by the Rust core.

The EVT 2.0 source's design (:mod:`megaevent.io.evt2`): opening reads the payload once in
64 MiB chunks to index it (the decoder state, the event count and the time bounds every 32 Ki
words); a range read then reads only the blocks that can hold it and decodes them in parallel
into :data:`megaevent.events.EVENT_DTYPE` records. The decoding is eventcv's, event for event
(see ``megaevent_core::formats::evt3``): words before the first TIME_HIGH are ignored, the 24-bit
time wraps when TIME_HIGH falls back by 4085 of its 4096 steps or more, and a smaller fall is a
time that steps back, which the recording's order check refuses. Word types EVT 3.0 does not
define, and vectors reaching past x 2047, make the file an error naming the byte (eventcv skips
the first and drops the events of the second without a word).
"""

from __future__ import annotations

import numpy as np

from .. import _core
from .errors import RecordingError
from .evt2 import Evt2Source


class Evt3Source(Evt2Source):
    """The source of EVT 3.0 files: :class:`~megaevent.io.evt2.Evt2Source` with the EVT 3.0 index
    and decoder (its 64 MiB index chunks are whole blocks of 32 Ki 2-byte words too)."""

    format = "evt3"

    def _new_index(self) -> _core.Evt3Index:
        return _core.Evt3Index(self.header.header_bytes)

    def _extend(self, chunk: np.ndarray) -> None:
        try:
            self._index.extend(chunk)
        except ValueError as exc:  # a damaged payload; the message names the byte
            raise RecordingError(self.path, str(exc)) from None

    _decode = staticmethod(_core.evt3_read)
