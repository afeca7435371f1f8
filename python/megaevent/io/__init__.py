"""Reading real event recordings: every format of the event VPR datasets, lazily by time.

    >>> from megaevent.io import read_events, open_recording
    >>> events, sensor_size = read_events("drive.raw", sensor_size=(1280, 720))
    >>> with open_recording("traverse.h5") as rec:
    ...     for batch in rec.iter_windows(50_000, "accumulate"):
    ...         batch.frames, batch.t_start, batch.n_events

Formats (by extension): Prophesee RAW EVT 2.0 / 3.0 and DAT, AEDAT 4.0 and text (decoded by
eventcv), AEDAT 2.0 (DAVIS addresses, decoded with NumPy); HDF5 in the Prophesee, NSAVP, DSEC
and plain layouts (h5py); ROS1 bags with ``dvs_msgs/EventArray`` or
``event_camera_msgs/EventPacket`` (rosbags, EVT payloads decoded by eventcv); NumPy
``.npy``/``.npz``. ``sources.FORMATS`` lists each with where its sensor size and time unit come
from (text files state neither: ``sensor_size`` and ``time_unit`` are required for them).
"""

from .errors import MissingCodecError, RecordingError, SensorSizeError, TruncatedFileError, UnsortedEventsError, UnsupportedFormatError
from .recording import EventArray, EventRecording, FrameBatch, iter_windows, open_recording, read_events, regular_windows

__all__ = [
    "EventArray", "EventRecording", "FrameBatch", "MissingCodecError", "RecordingError", "SensorSizeError",
    "TruncatedFileError", "UnsortedEventsError", "UnsupportedFormatError", "iter_windows", "open_recording",
    "read_events", "regular_windows",
]
