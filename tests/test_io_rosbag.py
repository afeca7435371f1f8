"""ROS1 bags with dvs_msgs/EventArray, written here with rosbags: read message by message, and
equal to what eventcv's own bag reader returns for the same file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags (io extra) is not installed")

from rosbags.rosbag1 import Writer  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

from megaevent.io import TruncatedFileError, open_recording, read_events  # noqa: E402
from megaevent.io.errors import RecordingError, UnsupportedFormatError  # noqa: E402

EVENT = "uint16 x\nuint16 y\ntime ts\nbool polarity\n"
ARRAY = "std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n"


def write_dvs_bag(path: Path, messages: int = 40, per_msg: int = 250, seed: int = 0, topic: str = "/dvs/events",
                  t0_s: int = 1_587_452_590, step_ns: int = 40_000) -> np.ndarray:
    """A DAVIS346-sized bag; returns the events as (x, y, t µs, p) rows."""
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register({**get_types_from_msg(EVENT, "dvs_msgs/msg/Event"), **get_types_from_msg(ARRAY, "dvs_msgs/msg/EventArray")})
    Event, Array = store.types["dvs_msgs/msg/Event"], store.types["dvs_msgs/msg/EventArray"]
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    rng = np.random.default_rng(seed)
    rows = []
    with Writer(path) as w:
        conn = w.add_connection(topic, "dvs_msgs/msg/EventArray", typestore=store)
        other = w.add_connection("/dvs/imu_count", "std_msgs/msg/UInt32", typestore=store)
        ns = t0_s * 10**9
        for k in range(messages):
            evs = []
            for _ in range(per_msg):
                ns += int(rng.integers(0, step_ns))
                x, y, p = int(rng.integers(0, 346)), int(rng.integers(0, 260)), bool(rng.integers(0, 2))
                evs.append(Event(x=x, y=y, ts=Time(sec=ns // 10**9, nanosec=ns % 10**9), polarity=p))
                rows.append((x, y, ns // 1000, int(p)))
            msg = Array(header=Header(seq=k, stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="davis"), height=260, width=346, events=evs)
            w.write(conn, ns + 1_000_000, store.serialize_ros1(msg, "dvs_msgs/msg/EventArray"))
            w.write(other, ns + 2_000_000, store.serialize_ros1(store.types["std_msgs/msg/UInt32"](data=k), "std_msgs/msg/UInt32"))
    return np.array(rows, np.int64)


def test_dvs_bag_reads_like_eventcvs_own_bag_reader(tmp_path: Path):
    import eventcv

    truth = write_dvs_bag(tmp_path / "dvs.bag")
    ev, size = read_events(tmp_path / "dvs.bag")
    assert size == (346, 260)
    theirs = eventcv.load(str(tmp_path / "dvs.bag"), topic="/dvs/events").numpy().astype(np.int64)
    ours = np.stack([ev["x"], ev["y"], ev["t"], ev["p"]], 1).astype(np.int64)
    np.testing.assert_array_equal(ours, theirs)
    np.testing.assert_array_equal(ours, truth)


def test_dvs_bag_time_range_reads_only_the_range(tmp_path: Path):
    truth = write_dvs_bag(tmp_path / "dvs.bag")
    with open_recording(tmp_path / "dvs.bag") as rec:
        t0, t1 = int(truth[3000, 2]), int(truth[6100, 2])
        part = rec.read(t0, t1)
        sel = truth[(truth[:, 2] >= t0) & (truth[:, 2] < t1)]
        np.testing.assert_array_equal(part["t"], sel[:, 2])
        assert rec.time_range() == (int(truth[0, 2]), int(truth[-1, 2]))
        frames = np.concatenate([b.frames for b in rec.iter_windows(100_000, "histogram")])
        assert frames.sum() == sum(len(rec.read(int(a), int(b))) for a, b in rec.windows(100_000))


def test_bag_topic_must_name_an_event_topic(tmp_path: Path):
    write_dvs_bag(tmp_path / "dvs.bag", messages=2)
    with pytest.raises(UnsupportedFormatError, match="/dvs/imu_count"):
        open_recording(tmp_path / "dvs.bag", topic="/davis/left/events")


def test_two_event_topics_need_a_topic_argument(tmp_path: Path):
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register({**get_types_from_msg(EVENT, "dvs_msgs/msg/Event"), **get_types_from_msg(ARRAY, "dvs_msgs/msg/EventArray")})
    with Writer(tmp_path / "two.bag") as w:
        for topic in ("/left/events", "/right/events"):
            w.add_connection(topic, "dvs_msgs/msg/EventArray", typestore=store)
    with pytest.raises(RecordingError, match="several event topics"):
        open_recording(tmp_path / "two.bag")


def test_truncated_bag_is_reported(tmp_path: Path):
    write_dvs_bag(tmp_path / "dvs.bag")
    data = (tmp_path / "dvs.bag").read_bytes()
    (tmp_path / "cut.bag").write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(TruncatedFileError, match="cut.bag"):
        read_events(tmp_path / "cut.bag")


# The spool file of an event_camera_msgs/EventPacket bag ---------------------------------------

SAMPLE_BAG = "rosbag_event_camera_msgs/event_camera_py_test_events_1.bag"

#: Opens the bag (optionally stalling after the first packet read, so a signal lands while the
#: spool is being written), says so on stdout, then waits to be signalled.
CHILD = r"""
import signal, sys, time
from megaevent.io import open_recording
from megaevent.io import rosbag as sources

bag, stall, handler = sys.argv[1], sys.argv[2] == "stall", sys.argv[3]
if handler == "exit":
    def on_term(signum, frame):
        raise SystemExit(3)
    signal.signal(signal.SIGTERM, on_term)
if stall:
    messages = sources.BagSource._messages
    def slow(self, *args, **kwargs):
        for k, item in enumerate(messages(self, *args, **kwargs)):
            if k == 1:
                print("spooling", flush=True)
                time.sleep(60)
            yield item
    sources.BagSource._messages = slow
rec = open_recording(bag)
print("open", rec.n_events, len(rec.read()), flush=True)
time.sleep(60)
"""


def run_and_terminate(tmp_path: Path, bag: Path, stall: bool, handler: str = "default"):
    import os
    import signal
    import subprocess
    import sys

    tmpdir = tmp_path / "tmpdir"
    tmpdir.mkdir()
    env = {**os.environ, "TMPDIR": str(tmpdir), "TEMP": str(tmpdir), "TMP": str(tmpdir)}
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(bag), "stall" if stall else "-", handler], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = child.stdout.readline()  # type: ignore[union-attr]
        assert line.startswith("spooling" if stall else "open"), (line, child.stderr.read())  # type: ignore[union-attr]
        if stall:  # the spool file exists while it is being written, in the private TMPDIR
            assert [p.name for p in tmpdir.iterdir() if p.name.startswith("megaevent-bag-")], list(tmpdir.iterdir())
        child.send_signal(signal.SIGTERM)
        child.wait(30)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    return child.returncode, line, sorted(p.name for p in tmpdir.iterdir())


@pytest.mark.skipif(not hasattr(__import__("signal"), "SIGKILL"), reason="POSIX signals")
@pytest.mark.parametrize("stall", [False, True], ids=["open", "while-spooling"])
def test_sigterm_leaves_no_spool_file_and_still_terminates(tmp_path: Path, events_dir: Path, stall: bool):
    import signal

    rc, line, left = run_and_terminate(tmp_path, events_dir / SAMPLE_BAG, stall)
    assert left == []  # no megaevent-bag-*.raw behind, as after Ctrl-C
    assert rc == -signal.SIGTERM  # SIGTERM's default action is kept: the process died of it
    if not stall:
        assert line.split() == ["open", "343474", "343474"]


@pytest.mark.skipif(not hasattr(__import__("signal"), "SIGKILL"), reason="POSIX signals")
def test_sigterm_during_spooling_runs_the_programs_own_handler_and_leaves_no_spool_file(tmp_path: Path, events_dir: Path):
    rc, _, left = run_and_terminate(tmp_path, events_dir / SAMPLE_BAG, stall=True, handler="exit")
    assert rc == 3 and left == []


def test_spool_file_is_gone_once_eventcv_has_it_open_and_reads_still_work(tmp_path: Path, events_dir: Path, monkeypatch):
    import signal
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    before = signal.getsignal(signal.SIGTERM)
    with open_recording(events_dir / SAMPLE_BAG) as rec:
        assert list(tmp_path.iterdir()) == []
        assert signal.getsignal(signal.SIGTERM) is before  # the handler set while spooling is taken back
        full = rec.read()
        assert len(full) == 343474
        t = full["t"]
        mid = int(t[len(t) // 2])
        np.testing.assert_array_equal(rec.read(mid, mid + 20_000), full[(t >= mid) & (t < mid + 20_000)])
    assert list(tmp_path.iterdir()) == []
