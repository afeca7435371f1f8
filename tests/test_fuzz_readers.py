"""The Python readers under hostile bytes (issue 26): every event reader of ``megaevent.io`` (the
RAW, DAT, AEDAT 2.0 and 4.0 headers, EVT 2.0 and 3.0, DAT, AEDAT 2.0 and 4.0 payloads, text,
HDF5, NumPy), the GPS readers (NMEA, CSV) and the generic dataset's positions CSV, on valid files
written here or shared samples and on copies that hypothesis mutates (bytes flipped, inserted,
deleted, copied over, the file cut).

The contract: a valid file reads exactly what was written (a NumPy decoder written here is the
reference where the payload is decoded in this project), also when only its header's comment
lines changed; any other file reads, or raises the project's error naming the file
(:class:`~megaevent.io.RecordingError`; for GPS and positions files a ``ValueError`` naming it),
never another exception type, and answers within a deadline (a hang is a failure).

Short by default (``EXAMPLES`` per reader, the file in well under a minute on two busy cores);
``MEGAEVENT_FUZZ=1`` runs 2000 examples each, ``MEGAEVENT_FUZZ_EXAMPLES=N`` any number."""

from __future__ import annotations

import atexit
import contextlib
import datetime as dt
import faulthandler
import functools
import os
import shutil
import signal
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator, List, Sequence, Tuple

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from megaevent.io import RecordingError, SensorSizeError, TruncatedFileError, UnsortedEventsError, read_events
from megaevent.io.headers import read_aedat2_header, read_aedat4_header, read_dat_header, read_raw_header
from tests.test_io_evt2 import HEADER as EVT2_HEADER
from tests.test_io_evt2 import decode as decode_evt2
from tests.test_io_evt2 import sorted_stream

EXAMPLES = int(os.environ.get("MEGAEVENT_FUZZ_EXAMPLES", 2000 if os.environ.get("MEGAEVENT_FUZZ") == "1" else 25))
#: Seconds one read may take before it counts as a hang (the files here read in milliseconds).
DEADLINE_S = 20
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=os.environ.get("MEGAEVENT_FUZZ") != "1",
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture, HealthCheck.data_too_large])


class Hang(Exception):
    """A read that did not answer within DEADLINE_S."""


@contextlib.contextmanager
def deadline(seconds: float = DEADLINE_S) -> Iterator[None]:
    """SIGALRM interrupts a Python-level loop; a native loop that never returns to Python is
    caught by faulthandler, which dumps every thread's stack and exits the run."""
    if os.environ.get("MEGAEVENT_FUZZ_DEADLINE") == "libfuzzer":  # under atheris, whose -timeout owns SIGALRM
        yield
        return

    def on_alarm(signum: int, frame: Any) -> None:
        raise Hang(f"no answer in {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    faulthandler.dump_traceback_later(seconds * 3, exit=True)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        faulthandler.cancel_dump_traceback_later()


def outcome(path: Path, read: Callable[[], Any]) -> Any:
    """``read()``'s result, or the RecordingError it raised, checked to name ``path``; any other
    exception propagates and fails the example."""
    with deadline():
        try:
            return read()
        except RecordingError as exc:
            assert exc.path == path and str(path) in str(exc), f"the error does not name {path}: {exc}"
            return exc


# --- mutations ---------------------------------------------------------------------------------

_POS = st.integers(0, 1 << 30)
OPS = st.one_of(
    st.tuples(st.just("flip"), _POS, st.integers(1, 255)),
    st.tuples(st.just("cut"), _POS),
    st.tuples(st.just("insert"), _POS, st.binary(min_size=1, max_size=16)),
    st.tuples(st.just("delete"), _POS, st.integers(1, 64)),
    st.tuples(st.just("copy"), _POS, _POS, st.integers(1, 64)),
)
MUTATIONS = st.lists(OPS, min_size=1, max_size=4)
FLIPS = st.lists(st.tuples(st.just("flip"), _POS, st.integers(1, 255)), min_size=1, max_size=6)


def mutate(data: bytes, ops: Sequence[Tuple[Any, ...]], lo: int = 0, hi: int = -1) -> bytes:
    """``data`` with ``ops`` applied, each position taken into ``[lo, hi)`` (default: the whole file)."""
    b = bytearray(data)
    for op in ops:
        end = len(b) if hi < 0 else min(hi, len(b))
        if end <= lo:
            break
        at = lo + op[1] % (end - lo)
        if op[0] == "flip":
            b[at] ^= op[2]
        elif op[0] == "cut":
            del b[at:]
        elif op[0] == "insert":
            b[at:at] = op[2]
        elif op[0] == "delete":
            del b[at:at + op[2]]
        else:
            src = lo + op[2] % (end - lo)
            b[at:at + op[3]] = b[src:src + op[3]]
    return bytes(b)


#: Header comment lines: keys no reader gives a meaning (``%`` or ``#`` is prepended).
COMMENTS = st.lists(st.tuples(st.sampled_from(["comment", "note", "x_fuzz", "integrator_name", "Date"]),
                              st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=40)),
                    min_size=1, max_size=5)


def same_events(got: np.ndarray, want: np.ndarray) -> None:
    assert len(got) == len(want), (len(got), len(want))
    for k in ("x", "y", "t", "p"):
        assert np.array_equal(got[k].astype(np.int64), want[k].astype(np.int64)), k


@pytest.fixture(scope="module")
def scratch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


# --- headers on their own ------------------------------------------------------------------------

def _samples(events_dir: Path) -> List[Tuple[str, bytes]]:
    return [(".raw", EVT2_HEADER + sorted_stream(64).astype("<u4").tobytes()),
            (".raw", (events_dir / "prophesee_evt3/expelliarmus_evt3_pedestrians_5000.raw").read_bytes()[:4096]),
            (".dat", (events_dir / "prophesee_dat/tonic_sample_ncars.dat").read_bytes()[:4096]),
            (".aedat4", (events_dir / "aedat4/tonic_sample_dvxplorer.aedat4").read_bytes()),
            (".aedat", aedat2_file(*aedat2_events(8, 0)))]


HEADER_READERS = {".raw": read_raw_header, ".dat": read_dat_header, ".aedat4": read_aedat4_header, ".aedat": read_aedat2_header}


@FUZZ
@given(which=st.integers(0, 4), ops=MUTATIONS)
def test_header_parsers_return_or_raise_the_recording_error_naming_the_file(events_dir: Path, scratch: Path, which: int, ops) -> None:
    suffix, data = _samples(events_dir)[which]
    path = scratch / f"header{suffix}"
    path.write_bytes(mutate(data, ops, 0, 600))
    for reader in {HEADER_READERS[suffix], read_raw_header, read_dat_header, read_aedat4_header, read_aedat2_header}:
        outcome(path, lambda: reader(path))


def test_an_aedat4_header_size_below_zero_is_a_recording_error(events_dir: Path, tmp_path: Path) -> None:
    """Found by atheris: a negative IOHeader size reached ``f.read``, whose ValueError named no file."""
    data = bytearray(_shared(events_dir, "aedat4/tonic_sample_dvxplorer.aedat4"))
    data[14:18] = (-5).to_bytes(4, "little", signed=True)
    path = tmp_path / "negative.aedat4"
    path.write_bytes(bytes(data))
    for read in (read_aedat4_header, read_events):
        with pytest.raises(RecordingError, match=r"negative.aedat4: the AEDAT 4.0 header size field is -5"):
            read(path)


# --- EVT 2.0: the Rust core's decoder against the NumPy one ---------------------------------------

EVT2_WORDS = sorted_stream(3000, seed=5)


def _evt2_check(path: Path, header: bytes, words: np.ndarray) -> None:
    want = decode_evt2(words)
    got = outcome(path, lambda: read_events(path))
    if isinstance(got, RecordingError):
        outside = bool(((want["x"] >= 640) | (want["y"] >= 480)).any())
        unsorted = bool((np.diff(want["t"]) < 0).any())
        assert (isinstance(got, SensorSizeError) and outside) or (isinstance(got, UnsortedEventsError) and unsorted), got
    else:
        same_events(got[0], want)


@FUZZ
@given(ops=FLIPS)
def test_evt2_payload_flips_read_as_the_numpy_decoder_reads_them(scratch: Path, ops) -> None:
    path = scratch / "flips.raw"
    payload = mutate(EVT2_WORDS.astype("<u4").tobytes(), ops)
    path.write_bytes(EVT2_HEADER + payload)
    _evt2_check(path, EVT2_HEADER, np.frombuffer(payload, "<u4"))


@FUZZ
@given(keep=st.integers(0, len(EVT2_HEADER) + 4 * len(EVT2_WORDS)))
def test_evt2_cut_anywhere_is_truncated_or_a_prefix(scratch: Path, keep: int) -> None:
    path = scratch / "cut.raw"
    path.write_bytes((EVT2_HEADER + EVT2_WORDS.astype("<u4").tobytes())[:keep])
    got = outcome(path, lambda: read_events(path))
    payload = keep - len(EVT2_HEADER)
    if payload % 4 or payload < 0:
        assert isinstance(got, RecordingError), got  # inside the header or inside a word
    else:
        assert not isinstance(got, RecordingError), got
        same_events(got[0], decode_evt2(EVT2_WORDS[:payload // 4]))


@FUZZ
@given(comments=COMMENTS, at=st.integers(0, 2))
def test_evt2_header_comment_lines_change_nothing(scratch: Path, comments, at: int) -> None:
    lines = EVT2_HEADER.splitlines(keepends=True)
    extra = [f"% {k} {v}\n".encode() for k, v in comments]
    path = scratch / "comments.raw"
    path.write_bytes(b"".join(lines[:at] + extra + lines[at:]) + EVT2_WORDS.astype("<u4").tobytes())
    got = outcome(path, lambda: read_events(path))
    assert not isinstance(got, RecordingError), got
    same_events(got[0], decode_evt2(EVT2_WORDS))


@FUZZ
@given(ops=MUTATIONS)
def test_evt2_mutated_anywhere_reads_or_raises_naming_the_file(scratch: Path, ops) -> None:
    path = scratch / "any.raw"
    path.write_bytes(mutate(EVT2_HEADER + EVT2_WORDS.astype("<u4").tobytes(), ops))
    outcome(path, lambda: read_events(path))


# --- AEDAT 2.0: decoded in NumPy by megaevent; the reference is written here from the spec -------

AEDAT2_HEAD = (b"#!AER-DAT2.0\r\n# This is a raw AE data file created by the fuzz test\r\n"
               b"# AEChip: eu.seebetter.ini.chips.davis.DAVIS240C\r\n#End Of ASCII Header\r\n")


def aedat2_events(n: int, seed: int) -> Tuple[np.ndarray, np.ndarray]:
    """Big-endian (address, timestamp) records of ``n`` DVS events on a 240 x 180 sensor."""
    rng = np.random.default_rng(seed)
    x, y_up, p = rng.integers(0, 240, n), rng.integers(0, 180, n), rng.integers(0, 2, n)
    a = (y_up.astype(np.uint32) << 22) | (x.astype(np.uint32) << 12) | (p.astype(np.uint32) << 11)
    t = np.sort(rng.integers(0, 1 << 20, n)).astype(np.uint32)
    return a, t


def aedat2_file(a: np.ndarray, t: np.ndarray, head: bytes = AEDAT2_HEAD) -> bytes:
    rec = np.empty(len(a), [("a", ">u4"), ("t", ">u4")])
    rec["a"], rec["t"] = a, t
    return head + rec.tobytes()


def aedat2_reference(payload: bytes) -> np.ndarray:
    """jAER's DAVIS layout: bit 31 APS/IMU and bit 10 external events skipped, y (from the bottom)
    in bits 22-30, x in 12-21, polarity in 11; the 32-bit µs counter unwrapped where it falls by
    more than half its range."""
    rec = np.frombuffer(payload[: len(payload) // 8 * 8], [("a", ">u4"), ("t", ">u4")])
    a, t = rec["a"].astype(np.int64), rec["t"].astype(np.int64)
    wraps = np.concatenate([[0], np.cumsum(t[:-1] - t[1:] > (1 << 31))]) if len(t) else np.zeros(0, np.int64)
    t = t + (wraps << 32)
    keep = ((a >> 31) & 1 == 0) & ((a >> 10) & 1 == 0)
    out = np.zeros(int(keep.sum()), [("x", "i8"), ("y", "i8"), ("t", "i8"), ("p", "i8")])
    out["x"], out["t"], out["p"] = (a[keep] >> 12) & 0x3FF, t[keep], (a[keep] >> 11) & 1
    out["y"] = 179 - ((a[keep] >> 22) & 0x1FF)
    return out


AEDAT2_A, AEDAT2_T = aedat2_events(2000, 1)


@FUZZ
@given(ops=FLIPS)
def test_aedat2_payload_flips_read_as_the_reference_reads_them(scratch: Path, ops) -> None:
    path = scratch / "flips.aedat"
    data = aedat2_file(AEDAT2_A, AEDAT2_T)
    data = mutate(data, ops, len(AEDAT2_HEAD))
    path.write_bytes(data)
    want = aedat2_reference(data[len(AEDAT2_HEAD):])
    got = outcome(path, lambda: read_events(path))
    if isinstance(got, RecordingError):
        outside = bool(((want["x"] >= 240) | (want["y"] < 0)).any())
        unsorted = bool((np.diff(want["t"]) < 0).any())
        assert (isinstance(got, SensorSizeError) and outside) or (isinstance(got, UnsortedEventsError) and unsorted), got
    else:
        same_events(got[0], want)


@FUZZ
@given(comments=COMMENTS, keep=st.integers(0, len(AEDAT2_HEAD) + 8 * 2000))
def test_aedat2_comment_lines_change_nothing_and_a_cut_is_truncated_or_a_prefix(scratch: Path, comments, keep: int) -> None:
    lines = AEDAT2_HEAD.splitlines(keepends=True)
    head = b"".join(lines[:2] + [f"# {k} {v}\r\n".encode() for k, v in comments] + lines[2:])
    path = scratch / "comments.aedat"
    path.write_bytes(aedat2_file(AEDAT2_A, AEDAT2_T, head))
    got = outcome(path, lambda: read_events(path))
    assert not isinstance(got, RecordingError), got
    same_events(got[0], aedat2_reference(aedat2_file(AEDAT2_A, AEDAT2_T, b"")))
    data = aedat2_file(AEDAT2_A, AEDAT2_T)[:keep]
    path.write_bytes(data)
    got = outcome(path, lambda: read_events(path))
    payload = keep - len(AEDAT2_HEAD)
    if payload >= 0 and payload % 8 == 0:
        assert not isinstance(got, RecordingError), got
        same_events(got[0], aedat2_reference(data[len(AEDAT2_HEAD):]))
    else:
        assert isinstance(got, RecordingError), got


@FUZZ
@given(ops=MUTATIONS)
def test_aedat2_mutated_anywhere_reads_or_raises_naming_the_file(scratch: Path, ops) -> None:
    path = scratch / "any.aedat"
    path.write_bytes(mutate(aedat2_file(AEDAT2_A[:300], AEDAT2_T[:300]), ops))
    outcome(path, lambda: read_events(path))


# --- eventcv's formats: EVT 3.0, DAT, AEDAT 4.0, text ---------------------------------------------

def _shared(events_dir: Path, rel: str) -> bytes:
    return (events_dir / rel).read_bytes()


@FUZZ
@given(comments=COMMENTS)
def test_evt3_and_dat_header_comment_lines_change_nothing(events_dir: Path, scratch: Path, comments) -> None:
    for rel, size in (("prophesee_evt3/expelliarmus_evt3_pedestrians_5000.raw", (1280, 720)),
                      ("prophesee_dat/ncars_obj_004397_td.dat", (120, 100))):
        data = _shared(events_dir, rel)
        # The unchanged file's read; its x, y, p are the reference .npy's (its t differs by the
        # TIME_HIGH steps of the EVT 3.0 one's writer: test_io_real_samples.py).
        want, _ = read_events(events_dir / rel, size)
        ref = np.load(events_dir / rel.replace(Path(rel).suffix, ".npy"))
        assert all(np.array_equal(want[k].astype(np.int64), ref[k].astype(np.int64)) for k in "xyp")
        path = scratch / f"comments{Path(rel).suffix}"
        path.write_bytes(b"".join(f"% {k} {v}\n".encode() for k, v in comments) + data)
        got = outcome(path, lambda: read_events(path, size))
        assert not isinstance(got, RecordingError), got
        same_events(got[0], want)


EVENTCV_FILES = [("prophesee_evt3/expelliarmus_evt3_pedestrians_5000.raw", (1280, 720)), ("prophesee_dat/tonic_sample_ncars.dat", (304, 240)),
                 ("aedat4/tonic_sample_dvxplorer.aedat4", None)]


@FUZZ
@given(which=st.integers(0, len(EVENTCV_FILES) - 1), ops=MUTATIONS)
def test_eventcv_formats_mutated_anywhere_read_or_raise_naming_the_file(events_dir: Path, scratch: Path, which: int, ops) -> None:
    rel, size = EVENTCV_FILES[which]
    path = scratch / f"any{Path(rel).suffix}"
    path.write_bytes(mutate(_shared(events_dir, rel), ops))
    outcome(path, lambda: read_events(path, size))


@FUZZ
@given(keep=st.integers(0, 949_253))
def test_aedat4_cut_anywhere_is_truncated(events_dir: Path, scratch: Path, keep: int) -> None:
    data = _shared(events_dir, "aedat4/tonic_sample_dvxplorer.aedat4")
    path = scratch / "cut.aedat4"
    path.write_bytes(data[:keep % len(data)])
    got = outcome(path, lambda: read_events(path))
    assert isinstance(got, (TruncatedFileError, RecordingError)) and (keep % len(data) < 14 or isinstance(got, TruncatedFileError)), got


def text_events(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = np.zeros(n, [("x", "i8"), ("y", "i8"), ("t", "i8"), ("p", "i8")])
    out["t"] = np.sort(rng.integers(0, 1 << 24, n))
    out["x"], out["y"], out["p"] = rng.integers(0, 64, n), rng.integers(0, 48, n), rng.integers(0, 2, n)
    return out


TEXT = text_events(300, 2)
TEXT_BYTES = "".join(f"{e['t']} {e['x']} {e['y']} {e['p']}\n" for e in TEXT).encode()


def test_text_events_read_exactly(scratch: Path) -> None:
    path = scratch / "valid.txt"
    path.write_bytes(TEXT_BYTES)
    got = outcome(path, lambda: read_events(path, (64, 48), time_unit="us"))
    assert not isinstance(got, RecordingError), got
    same_events(got[0], TEXT)


@FUZZ
@given(ops=MUTATIONS)
def test_text_events_mutated_read_or_raise_naming_the_file(scratch: Path, ops) -> None:
    path = scratch / "any.txt"
    path.write_bytes(mutate(TEXT_BYTES, ops))
    outcome(path, lambda: read_events(path, (64, 48), time_unit="us"))


# --- HDF5 and NumPy -----------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def h5_bytes() -> bytes:
    """A plain-layout HDF5 file of TEXT's events (h5py), checked to read exactly."""
    h5py = pytest.importorskip("h5py")
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "valid.h5"
        with h5py.File(path, "w") as f:
            g = f.create_group("events")
            for k in ("x", "y", "t", "p"):
                g.create_dataset(k, data=TEXT[k].astype(np.int64 if k == "t" else np.uint16))
            f.attrs["width"], f.attrs["height"] = 64, 48
        got = outcome(path, lambda: read_events(path))
        assert not isinstance(got, RecordingError), got
        same_events(got[0], TEXT)
        return path.read_bytes()


@FUZZ
@given(ops=MUTATIONS)
def test_hdf5_mutated_anywhere_reads_or_raises_naming_the_file(scratch: Path, ops) -> None:
    path = scratch / "any.h5"
    path.write_bytes(mutate(h5_bytes(), ops))
    outcome(path, lambda: read_events(path))


@functools.lru_cache(maxsize=None)
def numpy_bytes(npy: bool) -> bytes:
    """TEXT's events as a structured .npy, or as an .npz of columns with a sensor_size."""
    with tempfile.TemporaryDirectory() as d:
        if npy:
            structured = np.zeros(len(TEXT), [("x", "<u2"), ("y", "<u2"), ("t", "<i8"), ("p", "i1")])
            for k in ("x", "y", "t", "p"):
                structured[k] = TEXT[k]
            np.save(Path(d) / "v.npy", structured)
            return (Path(d) / "v.npy").read_bytes()
        np.savez(Path(d) / "v.npz", x=TEXT["x"], y=TEXT["y"], t=TEXT["t"], p=TEXT["p"], sensor_size=np.array([64, 48]))
        return (Path(d) / "v.npz").read_bytes()


@FUZZ
@given(ops=MUTATIONS, npy=st.booleans())
def test_numpy_files_mutated_anywhere_read_or_raise_naming_the_file(scratch: Path, ops, npy: bool) -> None:
    path = scratch / ("any.npy" if npy else "any.npz")
    path.write_bytes(mutate(numpy_bytes(npy), ops))
    outcome(path, lambda: read_events(path, (64, 48)))


# --- bugs the fuzzing found, each fixed: damaged files are recording errors naming them ----------

def test_a_corrupt_aedat4_packet_is_a_recording_error_naming_the_file(events_dir: Path, tmp_path: Path) -> None:
    path = tmp_path / "corrupt.aedat4"
    path.write_bytes(mutate(_shared(events_dir, "aedat4/tonic_sample_dvxplorer.aedat4"), [("flip", 2342, 1)]))
    with pytest.raises(RecordingError, match="corrupt.aedat4"):
        read_events(path)


@pytest.mark.parametrize("at, xor", [(2104, 1), (2110, 1), (50000, 1), (942276, 1), (1448, 224)])  # the last one found by atheris
def test_a_damaged_hdf5_file_is_a_recording_error_naming_the_file(tmp_path: Path, at: int, xor: int) -> None:
    path = tmp_path / "damaged.h5"
    path.write_bytes(mutate(h5_bytes(), [("flip", at, xor)]))
    with pytest.raises(RecordingError, match="damaged.h5"):
        read_events(path)


def test_an_npz_with_a_damaged_zip_version_is_a_recording_error_naming_the_file(tmp_path: Path) -> None:
    data = bytearray(numpy_bytes(False))
    data[data.find(b"PK\x01\x02") + 6] = 205  # the first central record's "version needed to extract": 20.5, refused
    path = tmp_path / "damaged.npz"
    path.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="damaged.npz"):
        read_events(path, (64, 48))


def test_a_stated_sensor_size_of_zero_is_a_sensor_size_error_naming_the_file(tmp_path: Path) -> None:
    """Found by atheris: an HDF5 height attribute of 0 gave frames' ValueError, naming no file."""
    h5py = pytest.importorskip("h5py")
    path = tmp_path / "empty_sensor.h5"
    path.write_bytes(h5_bytes())
    with h5py.File(path, "r+") as f:
        f.attrs["height"] = 0
    with pytest.raises(SensorSizeError, match=r"empty_sensor.h5: the sensor size the file states is unusable \(sensor_size must be positive, "
                                               r"got 64 x 0\)"):
        read_events(path)


@pytest.mark.parametrize("old, new", [(b"'x'", b"&x'"), (b"}", b"|")])
def test_a_npy_with_a_damaged_header_is_a_recording_error_naming_the_file(tmp_path: Path, old: bytes, new: bytes) -> None:
    path = tmp_path / "damaged.npy"
    path.write_bytes(numpy_bytes(True).replace(old, new, 1))
    with pytest.raises(RecordingError, match="damaged.npy"):
        read_events(path, (64, 48))


# --- GPS: NMEA and CSV ------------------------------------------------------------------------------

def _nmea(body: str) -> str:
    check = 0
    for ch in body:
        check ^= ord(ch)
    return f"${body}*{check:02X}"


def _dm(value: float, width: int) -> str:
    deg = int(abs(value))
    return f"{deg:0{width}d}{(abs(value) - deg) * 60:07.4f}"


FIXES = [(i, -27.47 + i * 1e-4, 153.02 + i * 2e-4) for i in range(20)]


def nmea_text() -> str:
    lines = []
    for i, lat, lon in FIXES:
        hms = f"0130{i:02d}.00"
        ns, ew = ("S" if lat < 0 else "N"), ("E" if lon > 0 else "W")
        lines.append(_nmea(f"GPRMC,{hms},A,{_dm(lat, 2)},{ns},{_dm(lon, 3)},{ew},0.0,0.0,241226,,,A"))
        lines.append(_nmea(f"GPGGA,{hms},{_dm(lat, 2)},{ns},{_dm(lon, 3)},{ew},1,08,1.0,10.0,M,0.0,M,,"))
    return "\n".join(lines) + "\n"


GPS_CSV = "t,lat,lon\n" + "".join(f"{i * 1.0},{lat},{lon}\n" for i, lat, lon in FIXES)


def _gps_outcome(path: Path, read: Callable[[], Any]) -> Any:
    with deadline():
        try:
            return read()
        except ValueError as exc:
            assert str(path) in str(exc), f"the error does not name {path}: {type(exc).__name__}: {exc}"
            return exc


def test_valid_gps_files_read_exactly(scratch: Path) -> None:
    pytest.importorskip("pynmea2")
    from megaevent.gps import read_gps_csv, read_nmea

    (scratch / "valid.nmea").write_text(nmea_text())
    (scratch / "valid.csv").write_text(GPS_CSV)
    base = int(dt.datetime(2026, 12, 24, 1, 30, tzinfo=dt.timezone.utc).timestamp()) * 1_000_000  # the RMC date 241226, 01:30:00
    want_t = np.array([base + i * 1_000_000 for i, _, _ in FIXES])
    for track, t in ((read_nmea(scratch / "valid.nmea"), want_t), (read_gps_csv(scratch / "valid.csv"), want_t - base)):
        assert np.array_equal(track.t_us, t)
        np.testing.assert_allclose(track.lat, [f[1] for f in FIXES], atol=1e-6)
        np.testing.assert_allclose(track.lon, [f[2] for f in FIXES], atol=1e-6)


@FUZZ
@given(ops=MUTATIONS, nmea=st.booleans())
def test_gps_files_mutated_anywhere_read_or_raise_a_value_error_naming_the_file(scratch: Path, ops, nmea: bool) -> None:
    pytest.importorskip("pynmea2")
    from megaevent.gps import read_gps_csv, read_nmea

    path = scratch / ("any.nmea" if nmea else "any.csv")
    path.write_bytes(mutate((nmea_text() if nmea else GPS_CSV).encode(), ops))
    _gps_outcome(path, lambda: (read_nmea if nmea else read_gps_csv)(path))


@pytest.mark.parametrize("nmea, ops", [(True, [("copy", 137, 559, 64), ("cut", 236)]), (False, [("delete", 0, 21)])])
def test_gps_fuzz_findings_are_value_errors_naming_the_file(scratch: Path, nmea: bool, ops) -> None:
    """Found by the test above: a GGA whose quality field is no number (read_nmea raised int()'s
    ValueError, not naming the file), a CSV header without a delimiter (csv.Error)."""
    pytest.importorskip("pynmea2")
    from megaevent.gps import read_gps_csv, read_nmea

    path = scratch / ("found.nmea" if nmea else "found.csv")
    path.write_bytes(mutate((nmea_text() if nmea else GPS_CSV).encode(), ops))
    _gps_outcome(path, lambda: (read_nmea if nmea else read_gps_csv)(path))


# --- a dataset's positions CSV (the generic adapter) -----------------------------------------------

POSITIONS = "recording,t,lat,lon,split\n" + "".join(f"{name},{t},{-27.47 + t * 1e-9},{153.02 + t * 2e-9},{split}\n"
                                                      for name, split in (("ref.npy", "reference"), ("query.npy", "query"))
                                                      for t in range(0, 16_000_001, 1_000_000))


@functools.lru_cache(maxsize=None)
def dataset_root() -> Path:
    """Two 16 s recordings (a few events every 10 ms) beside which the positions CSV is written."""
    root = Path(tempfile.mkdtemp(prefix="megaevent-fuzz-dataset-"))
    atexit.register(shutil.rmtree, root, True)
    ev = np.zeros(1600, [("x", "<u2"), ("y", "<u2"), ("t", "<i8"), ("p", "i1")])
    ev["t"], ev["x"], ev["y"], ev["p"] = np.arange(1600) * 10_000, np.arange(1600) % 64, np.arange(1600) % 48, np.arange(1600) % 2
    for name in ("ref.npy", "query.npy"):
        np.save(root / name, ev)
    return root


def test_the_generic_dataset_reads_its_positions(scratch: Path) -> None:
    from megaevent.datasets.generic import Generic

    root = dataset_root()
    (root / "positions.csv").write_text(POSITIONS)
    sets = Generic(root, sensor_size=(64, 48), time_unit="us", window_us=1_000_000).window_sets()
    # 1 s windows from the first event (t = 0) to the last (15.99 s): 15 whole ones
    assert sorted(sets) == ["query", "reference"] and all(len(s) == 15 for s in sets.values())


@FUZZ
@given(ops=MUTATIONS)
def test_a_mutated_positions_csv_reads_or_raises_an_error_naming_it(scratch: Path, ops) -> None:
    from megaevent.datasets.generic import Generic

    root = dataset_root()
    path = root / "positions.csv"
    path.write_bytes(mutate(POSITIONS.encode(), ops))
    with deadline():
        try:
            Generic(root, sensor_size=(64, 48), time_unit="us", window_us=1_000_000).window_sets()
        except RecordingError as exc:  # a recording name changed into another file's
            assert exc.path is not None and str(exc.path) in str(exc)
        except (ValueError, FileNotFoundError) as exc:  # DatasetFileError, GpsCoverageError among them
            assert not isinstance(exc, UnicodeError) and (path.name in str(exc) or str(exc).startswith("generic:")), \
                f"{type(exc).__name__}: {exc}"


def test_a_positions_csv_that_is_no_utf8_is_an_error_naming_it() -> None:
    """Found by the test above: a byte that is no UTF-8 raised UnicodeDecodeError, naming no file."""
    from megaevent.datasets.generic import Generic

    root = dataset_root()
    (root / "positions.csv").write_bytes(b"\xf2" + POSITIONS.encode()[1:])
    with pytest.raises(ValueError, match="positions.csv: needs columns recording") as caught:
        Generic(root, sensor_size=(64, 48), time_unit="us", window_us=1_000_000).window_sets()
    assert not isinstance(caught.value, UnicodeError)


# --- coverage-guided: atheris, opt-in -------------------------------------------------------------

ATHERIS_HARNESS = """
import os, sys, tempfile
from pathlib import Path
import atheris
with atheris.instrument_imports():
    from megaevent.io import headers, recording, sources  # noqa: F401
    from tests import test_fuzz_readers as t
suffix, size = os.environ["SUFFIX"], eval(os.environ["SIZE"])
kw = {"time_unit": "us"} if suffix == ".txt" else {}
path = Path(tempfile.mkdtemp()) / ("f" + suffix)

def one(data):
    path.write_bytes(data)
    t.outcome(path, lambda: recording.read_events(path, size, **kw))

atheris.Setup(sys.argv, one)
atheris.Fuzz()
"""


def _atheris_seeds(events_dir: Path) -> List[Tuple[str, Any, bytes]]:
    evt3 = "prophesee_evt3/expelliarmus_evt3_pedestrians_5000.raw"
    return [(".raw", None, EVT2_HEADER + EVT2_WORDS[:500].astype("<u4").tobytes()), (".raw", (1280, 720), _shared(events_dir, evt3)),
            (".aedat", None, aedat2_file(AEDAT2_A[:200], AEDAT2_T[:200])), (".txt", (64, 48), TEXT_BYTES),
            (".dat", (304, 240), _shared(events_dir, "prophesee_dat/tonic_sample_ncars.dat")),
            (".aedat4", None, _shared(events_dir, "aedat4/tonic_sample_dvxplorer.aedat4")), (".h5", None, h5_bytes()),
            (".npy", (64, 48), numpy_bytes(True)), (".npz", (64, 48), numpy_bytes(False))]


@pytest.mark.skipif(os.environ.get("MEGAEVENT_FUZZ") != "1", reason="set MEGAEVENT_FUZZ=1 (and pip install atheris) to run")
def test_atheris_finds_nothing_in_any_reader(events_dir: Path, tmp_path: Path) -> None:
    """libFuzzer-guided mutation of each reader's seed for MEGAEVENT_FUZZ_SECONDS (default 30) each."""
    pytest.importorskip("atheris")
    import subprocess
    import sys

    seconds = os.environ.get("MEGAEVENT_FUZZ_SECONDS", "30")
    (tmp_path / "harness.py").write_text(ATHERIS_HARNESS)
    for k, (suffix, size, seed) in enumerate(_atheris_seeds(events_dir)):
        corpus = tmp_path / f"corpus{k}"
        corpus.mkdir()
        (corpus / "seed").write_bytes(seed)
        root = str(Path(__file__).resolve().parents[1])  # the tests package's parent, so the harness imports tests.*
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")])), "SUFFIX": suffix, "SIZE": repr(size), "MEGAEVENT_FUZZ_DEADLINE": "libfuzzer"}
        proc = subprocess.run([sys.executable, str(tmp_path / "harness.py"), str(corpus), f"-max_total_time={seconds}",
                               f"-max_len={max(len(seed) * 2, 4096)}", "-timeout=20"], capture_output=True, text=True, env=env,
                              cwd=tmp_path, timeout=int(seconds) * 4 + 300)
        done = [line for line in proc.stderr.splitlines() if "DONE" in line]
        print(f"{suffix} {size}: {done[-1] if done else proc.stderr[-200:]}")
        assert proc.returncode == 0, proc.stderr[-4000:]


def test_deadline_catches_a_python_loop() -> None:
    """The premise of 'never a hang': a read that loops is reported, not waited for."""
    with pytest.raises(Hang):
        with deadline(0.2):
            while True:
                pass


def test_mutate_applies_each_operation() -> None:
    data = bytes(range(10))
    assert mutate(data, [("flip", 3, 0xFF)]) == data[:3] + bytes([3 ^ 0xFF]) + data[4:]
    assert mutate(data, [("cut", 4)]) == data[:4]
    assert mutate(data, [("insert", 2, b"ab")]) == data[:2] + b"ab" + data[2:]
    assert mutate(data, [("delete", 1, 3)]) == data[:1] + data[4:]
    assert mutate(data, [("copy", 0, 5, 2)]) == data[5:7] + data[2:]
    assert mutate(data, [("flip", 0, 1)], lo=8) == data[:8] + bytes([8 ^ 1]) + data[9:]
