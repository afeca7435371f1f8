"""Real2Sim: the intensity frames recorded beside the events (DAVIS frames in AEDAT 4.0, the
``sensor_msgs/Image`` topic of Brisbane's bags), read through eventcv, matched to a dataset's
windows and described as I2E frames by ``megaevent eval DATA --i2e``."""

from __future__ import annotations

import datetime as dt
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags (io extra) is not installed")
eventcv = pytest.importorskip("eventcv", reason="eventcv (io extra) is not installed")

from rosbags.rosbag1 import Writer  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402
from tests.test_datasets import START, write_nmea  # noqa: E402
from tests.test_io_rosbag import ARRAY, EVENT  # noqa: E402

import megaevent  # noqa: E402
from megaevent.datasets import Brisbane  # noqa: E402
from megaevent.datasets.brisbane import TRAVERSES, VIDEO_BEGINNING  # noqa: E402
from megaevent.i2e import to_frames  # noqa: E402
from megaevent.io.errors import UnsupportedFormatError  # noqa: E402
from megaevent.io.intensity import open_intensity  # noqa: E402

W, H = 346, 260
FRAME_US = 40_000  # a DAVIS346 at 25 frames a second
TEXTURE = np.random.default_rng(7).integers(0, 256, (H, 4000), dtype=np.uint8)
PX_PER_S = 400  # the camera's view slides along the texture as the car drives


def view(seconds: float) -> np.ndarray:
    """What the camera sees ``seconds`` after the video began: a window into one long texture."""
    left = int(round(seconds * PX_PER_S)) % (TEXTURE.shape[1] - W)
    return np.ascontiguousarray(TEXTURE[:, left:left + W])


def store_with_dvs():
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register({**get_types_from_msg(EVENT, "dvs_msgs/msg/Event"), **get_types_from_msg(ARRAY, "dvs_msgs/msg/EventArray")})
    return store


def write_davis_bag(path: Path, t0_ns: int, seconds: float, frames_from_s: float = 0.0, frame_gap=None, images: bool = True,
                    seed: int = 0) -> dict:
    """A DAVIS346 bag: random events on /dvs/events from ``t0_ns`` for ``seconds``, and mono8 frames
    on /dvs/image_raw every 40 ms from ``t0_ns + frames_from_s`` (none inside ``frame_gap``, a
    ``(start_s, end_s)`` pair). Returns ``{stamp µs: image}``."""
    store = store_with_dvs()
    T = store.types
    Event, Array, Image = T["dvs_msgs/msg/Event"], T["dvs_msgs/msg/EventArray"], T["sensor_msgs/msg/Image"]
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    rng = np.random.default_rng(seed)
    written = {}
    with Writer(path) as w:
        ev = w.add_connection("/dvs/events", "dvs_msgs/msg/EventArray", typestore=store)
        im = w.add_connection("/dvs/image_raw", "sensor_msgs/msg/Image", typestore=store) if images else None
        for k in range(int(seconds * 10)):  # an event packet every 100 ms
            ns = t0_ns + k * 100_000_000
            ts = np.sort(rng.integers(ns, ns + 100_000_000, 300))
            evs = [Event(x=int(rng.integers(0, W)), y=int(rng.integers(0, H)), ts=Time(sec=int(t) // 10**9, nanosec=int(t) % 10**9),
                         polarity=bool(rng.integers(0, 2))) for t in ts]
            stamp = Time(sec=int(ts[-1]) // 10**9, nanosec=int(ts[-1]) % 10**9)
            w.write(ev, int(ts[-1]), store.serialize_ros1(Array(header=Header(seq=k, stamp=stamp, frame_id="davis"), height=H, width=W,
                                                                 events=evs), "dvs_msgs/msg/EventArray"))
        if im is None:
            return written
        n = int((seconds - frames_from_s) * 1e6 // FRAME_US)
        for k in range(n):
            ns = t0_ns + int(frames_from_s * 1e9) + k * FRAME_US * 1000
            s = (ns - t0_ns) / 1e9
            if frame_gap and frame_gap[0] <= s < frame_gap[1]:
                continue
            img = view(ns / 1e9 - VIDEO_AT)
            msg = Image(header=Header(seq=k, stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="davis"), height=H, width=W,
                        encoding="mono8", is_bigendian=0, step=W, data=img.ravel())
            w.write(im, ns, store.serialize_ros1(msg, "sensor_msgs/msg/Image"))
            written[ns // 1000] = img
    return written


VIDEO_AT = 0.0  # set per traverse by write_traverse: the ROS time (s) the views count from


def write_traverse(root: Path, name: str, **kw) -> dict:
    """One Brisbane traverse: its bag (events from 1 s before the video began, 4.5 s long) and an
    NMEA file driving north at about 111 m a second, so 25 m is a quarter of a second of views."""
    global VIDEO_AT
    bag_id, nmea = TRAVERSES[name]
    VIDEO_AT = VIDEO_BEGINNING[name]
    t0_ns = int(round((VIDEO_BEGINNING[name] - 1.0) * 1e9))
    frames = write_davis_bag(root / f"{bag_id}.bag", t0_ns, 4.5, seed=list(TRAVERSES).index(name), **kw)
    write_nmea(root / nmea, START, -27.4698 + np.arange(5) * 1e-3, 152.95)
    return frames


# ----------------------------------------------------------------------------- reading the frames


def test_davis_aedat4_frames_are_eventcvs_frames_as_rgb(events_dir: Path):
    path = events_dir / "aedat4" / "aestream_sample_davis346.aedat4"
    want = eventcv.open(str(path)).read_frames()
    assert len(want) == 3  # the README: 3 frames in this sample
    with open_intensity(path) as video:
        times = video.times(0, 2**62)
        stamps, images = video.read(int(times[0]), int(times[-1]) + 1)
        one_t, one = video.read(int(times[1]), int(times[1]) + 1)  # half-open: exactly one frame
    assert times.tolist() == [t for t, _ in want] == stamps.tolist()
    for (_, frame), img in zip(want, images):
        grey = frame.numpy()[0]
        assert img.shape == (260, 346, 3) and img.dtype == np.uint8
        assert all(np.array_equal(img[..., c], grey) for c in range(3))
    assert one_t.tolist() == [want[1][0]] and np.array_equal(one[0], images[1])


def test_bag_image_topic_is_read_by_time_in_bounded_chunks(tmp_path: Path):
    written = write_davis_bag(tmp_path / "d.bag", 1_587_452_590 * 10**9, 2.0)
    stamps = np.array(sorted(written))
    with open_intensity(tmp_path / "d.bag") as video:
        assert video.topic == "/dvs/image_raw"
        # chunks far smaller than the recording: nothing lost or doubled at their edges
        assert np.array_equal(video.times(int(stamps[0]), int(stamps[-1]) + 1, chunk_us=FRAME_US * 3 + 7), stamps)
        got_t, got = video.read(int(stamps[10]), int(stamps[13]))
    assert got_t.tolist() == stamps[10:13].tolist()
    for t, img in zip(got_t, got):
        assert np.array_equal(img, np.repeat(written[int(t)][..., None], 3, axis=-1))


def test_bag_without_an_image_topic_and_formats_without_frames_are_refused(tmp_path: Path, events_dir: Path):
    write_davis_bag(tmp_path / "events-only.bag", 1_587_452_590 * 10**9, 1.0, images=False)
    with pytest.raises(UnsupportedFormatError, match=r"events-only\.bag.*sensor_msgs/Image.*/dvs/events"):
        open_intensity(tmp_path / "events-only.bag")
    with pytest.raises(UnsupportedFormatError, match="not a sensor_msgs/Image topic"):
        open_intensity(events_dir / "rosbag_event_camera_msgs" / "event_camera_py_test_events_1.bag", topic="/event_camera/events")
    with pytest.raises(UnsupportedFormatError, match=r"sparklers_evt2\.raw: holds no intensity frames"):
        open_intensity(events_dir / "prophesee_evt2" / "sparklers_evt2.raw")


# ------------------------------------------------------------------------ windows -> Real2Sim frames


def test_each_window_takes_its_nearest_frame_within_the_gap_and_the_rest_are_counted(tmp_path: Path):
    from megaevent.eval.sets import intensity_set

    # no frames for 300 ms in the middle of the drive: windows there have no frame within 50 ms
    written = write_traverse(tmp_path, "sunset1", frames_from_s=0.013, frame_gap=(3.0, 3.3))
    ws = Brisbane(tmp_path, ["sunset1"]).window_sets()["sunset1"]
    s = intensity_set(ws, variant="saccade", seed=3)

    # the rule, in plain NumPy: nearest stamp to each window's centre, earlier on a tie, within its length
    stamps = np.array(sorted(written))
    centre = (ws.t_start + ws.t_end) / 2
    d = np.abs(stamps[None, :] - centre[:, None])
    nearest = stamps[np.argmin(d, axis=1)]
    keep = d.min(axis=1) <= (ws.t_end - ws.t_start)
    assert 0 < (~keep).sum() < len(ws)
    assert s.options["dropped"] == int((~keep).sum())
    assert np.array_equal(s.frame_time, nearest[keep])
    assert np.array_equal(s.positions, ws.positions()[keep])

    rows = [0, len(s) // 2, len(s) - 1]
    frames = s.load(rows)
    for row, frame in zip(rows, frames):
        image = np.repeat(written[int(s.frame_time[row])][..., None], 3, axis=-1)
        assert np.array_equal(frame, to_frames(image, "accumulate", "saccade", seed=3, first_index=row))
    # a worker's copy (pickled, reopening the bag itself) gives the same bytes
    import pickle

    assert all(np.array_equal(a, b) for a, b in zip(pickle.loads(pickle.dumps(s)).load(rows), frames))


def test_hdf5_only_traverse_names_the_missing_bag(tmp_path: Path):
    h5py = pytest.importorskip("h5py", reason="h5py (io extra) is not installed")
    from megaevent.datasets import DatasetFileError
    from megaevent.eval.sets import intensity_set

    bag_id, nmea = TRAVERSES["sunset1"]
    t = np.arange(int((VIDEO_BEGINNING["sunset1"] - 1) * 1e9), int((VIDEO_BEGINNING["sunset1"] + 4) * 1e9), 5_000_000, dtype=np.int64)
    with h5py.File(tmp_path / f"{bag_id}.hdf5", "w") as f:
        for k, v in {"t": t, "x": np.zeros(len(t), np.uint16), "y": np.zeros(len(t), np.uint16), "p": np.ones(len(t), np.uint8)}.items():
            f[k] = v
    write_nmea(tmp_path / nmea, START, -27.4698 + np.arange(5) * 1e-3, 152.95)
    ws = Brisbane(tmp_path, ["sunset1"]).window_sets()["sunset1"]
    with pytest.raises(DatasetFileError, match=rf"/dvs/image_raw.*{bag_id}\.bag, which is not below"):
        intensity_set(ws)


def run_eval(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(Path(megaevent.__file__).resolve().parents[1])}
    return subprocess.run([sys.executable, "-m", "megaevent", "eval", *args], capture_output=True, text=True, env=env, timeout=600)


def test_eval_real2sim_localises_a_brisbane_traverse_that_its_events_cannot(tmp_path: Path):
    """Both traverses see the same views at the same places; their events are noise. The I2E
    frames of the views find their place, the event windows do not."""
    pytest.importorskip("faiss", reason="faiss (eval extra) is not installed")
    data = tmp_path / "brisbane"
    data.mkdir()
    for name in ("sunset1", "daytime", "morning", "sunrise"):
        write_traverse(data, name)
    results = {}
    for mode in ("events", "real2sim"):
        out = tmp_path / mode
        r = run_eval(str(data), "--dataset", "brisbane", "--baseline", "thumbnail", "--no-figures", "--no-progress",
                     *(["--i2e"] if mode == "real2sim" else []), str(out))
        assert r.returncode == 0, r.stderr
        results[mode] = json.loads((out / "metrics.json").read_text())
    r1 = {mode: [p["recall"]["scorable"]["R@1"] for p in m["pairs"].values()] for mode, m in results.items()}
    print("R@1 (scorable), thumbnail baseline:", r1)
    assert len(r1["real2sim"]) == 3 and min(r1["real2sim"]) >= 0.9, r1
    assert max(r1["events"]) < 0.6, r1
    for p in results["real2sim"]["pairs"].values():
        assert p["query"]["i2e"]["variant"] == "saccade" and p["query"]["i2e"]["dropped"] == 0
    assert all("i2e" not in p["query"] for p in results["events"]["pairs"].values())


def test_eval_i2e_on_a_dataset_without_frames_names_the_file(tmp_path: Path):
    data = tmp_path / "brisbane"
    data.mkdir()
    for name in ("sunset1", "daytime", "morning", "sunrise"):
        bag_id, nmea = TRAVERSES[name]
        t0_ns = int(round((VIDEO_BEGINNING[name] - 1.0) * 1e9))
        write_davis_bag(data / f"{bag_id}.bag", t0_ns, 3.0, images=False, seed=len(name))
        write_nmea(data / nmea, START, -27.4698 + np.arange(4) * 1e-3, 152.95)
    r = run_eval(str(data), "--dataset", "brisbane", "--baseline", "thumbnail", "--i2e", "--no-progress", str(tmp_path / "out"))
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr and "dvs_vpr_2020-04-21-17-03-03.bag" in r.stderr and "sensor_msgs/Image" in r.stderr
    assert not (tmp_path / "out" / "metrics.json").exists()


def test_generic_dataset_of_davis_aedat4_recordings_takes_their_aps_frames(tmp_path: Path, events_dir: Path):
    """Any adapter's recordings work: a generic folder of the real DAVIS346 sample (3 APS frames, 40 ms apart)."""
    import shutil

    from megaevent.datasets import Generic
    from megaevent.eval.sets import intensity_set

    sample = events_dir / "aedat4" / "aestream_sample_davis346.aedat4"
    want = eventcv.open(str(sample)).read_frames()
    rows = ["recording,t,lat,lon,split"]
    for split in ("database", "queries"):
        shutil.copy(sample, tmp_path / f"{split}.aedat4")
        rows += [f"{split}.aedat4,{want[0][0] - 50_000 + k * 10_000},{-27.47 + k * 1e-5},152.95,{split}" for k in range(25)]
    (tmp_path / "positions.csv").write_text("\n".join(rows) + "\n")
    ws = Generic(tmp_path, window_us=20_000).window_sets()["queries"]
    s = intensity_set(ws, seed=1)
    stamps = {t: np.repeat(f.numpy()[0][..., None], 3, axis=-1) for t, f in want}
    assert set(s.frame_time.tolist()) <= set(stamps) and len(set(s.frame_time.tolist())) == 3
    for row, frame in enumerate(s.load(range(len(s)))):
        assert np.array_equal(frame, to_frames(stamps[int(s.frame_time[row])], "accumulate", "saccade", seed=1, first_index=row))
