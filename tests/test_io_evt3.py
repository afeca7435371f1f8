"""EVT 3.0 decoded by the Rust core (megaevent.io.evt3): event for event equal to eventcv on the
shared samples and on generated files, to a plain NumPy decoder written here, to faery where it
is installed; range reads equal filtering the full read; same bytes whatever the thread count;
damaged files refused with the byte named."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import megaevent
from megaevent.events import EVENT_DTYPE
from megaevent.io import open_recording, read_events
from megaevent.io.errors import RecordingError, TruncatedFileError
from megaevent.io.eventcv_source import EventcvSource
from megaevent.io.evt3 import Evt3Source
from megaevent.io.headers import read_raw_header

SHARED = Path(os.environ.get("MEGAEVENT_SHARED", "/work/shared")) / "data" / "events" / "prophesee_evt3"
SAMPLES = ["expelliarmus_evt3_pedestrians_5000", "expelliarmus_evt3_sample"]
HEADER = b"% evt 3.0\n% format EVT3;height=720;width=1280\n% end\n"
INT64 = (-(1 << 63), (1 << 63) - 1)


def sample(name: str) -> Path:
    if not SHARED.is_dir():
        pytest.skip(f"the shared EVT 3.0 samples are not at {SHARED} (set MEGAEVENT_SHARED)")
    return SHARED / f"{name}.raw"


# A generated EVT 3.0 stream, written word by word --------------------------------------------

def y_(v): return v
def x_(v, on): return 0x2000 | (on << 11) | v
def base_(v, on): return 0x3000 | (on << 11) | v
def v12(m): return 0x4000 | m
def v8(m): return 0x5000 | m
def low_(v): return 0x6000 | v
def high_(v): return 0x8000 | v


def generated(seed: int, n_rows: int = 40_000):
    """(words, events): rows of vectors (VECT_12, VECT_8) and single events (ADDR_X), ON and OFF,
    under a time that climbs through several 2^24 µs wraps of TIME_HIGH, with triggers between.
    The events are what the format means, written down as the words are."""
    rng = np.random.default_rng(seed)
    words, events = [0xA001, y_(5)], []  # words before the first TIME_HIGH are ignored
    t = int(rng.integers(0, 1 << 24))
    high = t >> 12
    words += [high_(high & 0xFFF), low_(t & 0xFFF)]
    for _ in range(n_rows):
        t += int(rng.integers(0, 3000))
        if (t >> 12) != high:
            high = t >> 12
            words.append(high_(high & 0xFFF))
        words.append(low_(t & 0xFFF))
        row = int(rng.integers(0, 720))
        words.append(y_(row | (int(rng.integers(0, 2)) << 11)))  # bit 11, the system type, is not y
        for _ in range(int(rng.integers(1, 4))):
            if rng.random() < 0.5:
                col, on = int(rng.integers(0, 1280)), int(rng.integers(0, 2))
                words.append(x_(col, on))
                events.append((col, row, t, on))
            else:
                col, on = int(rng.integers(0, 1280 - 40)), int(rng.integers(0, 2))
                words.append(base_(col, on))
                for width, kind in ((12, v12), (8, v8), (12, v12)):
                    mask = int(rng.integers(0, 1 << width))
                    words.append(kind(mask))
                    events += [(col + j, row, t, on) for j in range(width) if mask >> j & 1]
                    col += width
        if rng.random() < 0.05:
            words.append(0xA000 | int(rng.integers(0, 4096)))  # an external trigger: no CD event
    ev = np.zeros(len(events), EVENT_DTYPE)
    if events:
        a = np.array(events, np.int64)
        ev["x"], ev["y"], ev["t"], ev["p"] = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    return np.array(words, "<u2"), ev


def write_raw(path: Path, words: np.ndarray, header: bytes = HEADER) -> Path:
    path.write_bytes(header + np.asarray(words, "<u2").tobytes())
    return path


def ours(path: Path, t0: int = INT64[0], t1: int = INT64[1]) -> np.ndarray:
    src = Evt3Source(path, read_raw_header(path))
    try:
        return np.array(src.read(t0, t1))
    finally:
        src.close()


def eventcv_events(path: Path) -> np.ndarray:
    src = EventcvSource(path, "evt3", None)
    try:
        rows = src.read(*INT64)
    finally:
        src.close()
    ev = np.zeros(len(rows), EVENT_DTYPE)
    for f in "xytp":
        ev[f] = rows[f]
    return ev


def numpy_decode(words: np.ndarray) -> np.ndarray:
    """The format decoded word by word in plain Python, as eventcv decodes it: nothing before the
    first TIME_HIGH, TIME_HIGH clears TIME_LOW, a fall of 4085 steps or more is a wrap."""
    out, base, t, y, bx, pol = [], None, 0, 0, 0, 0
    for w in words.tolist():
        kind, d = w >> 12, w & 0xFFF
        if base is None and kind != 0x8:
            continue
        if kind == 0x8:
            if base is None:
                base = d << 12
            else:
                wraps = (base >> 24) + ((base >> 12 & 0xFFF) - d >= 4085)
                base = (wraps << 24) | (d << 12)
            t = base
        elif kind == 0x6:
            t = base + d
        elif kind == 0x0:
            y = d & 0x7FF
        elif kind == 0x2:
            out.append((d & 0x7FF, y, t, d >> 11))
        elif kind == 0x3:
            bx, pol = d & 0x7FF, d >> 11
        elif kind in (0x4, 0x5):
            width = 12 if kind == 0x4 else 8
            out += [(bx + j, y, t, pol) for j in range(width) if d >> j & 1]
            bx += width
    ev = np.zeros(len(out), EVENT_DTYPE)
    if out:
        a = np.array(out, np.int64)
        ev["x"], ev["y"], ev["t"], ev["p"] = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    return ev


def payload_words(path: Path) -> np.ndarray:
    return np.frombuffer(path.read_bytes()[read_raw_header(path).header_bytes:], "<u2")


# Equal to the peers --------------------------------------------------------------------------

@pytest.mark.parametrize("name", SAMPLES)
def test_samples_equal_eventcv_the_numpy_decoder_and_the_reference_xyp(name: str):
    path = sample(name)
    got = ours(path)
    np.testing.assert_array_equal(got, eventcv_events(path))
    np.testing.assert_array_equal(got, numpy_decode(payload_words(path)))
    ref = np.load(SHARED / f"{name}.npy")  # expelliarmus's: its t is off (see the samples' README)
    assert len(ref) == len(got)
    for f in "xyp":
        np.testing.assert_array_equal(got[f], ref[f].astype(np.int64))
    rec = open_recording(path, (1280, 720))
    assert rec.format == "evt3" and rec.n_events == len(got)


def test_a_generated_file_with_wraps_reads_back_exactly_and_equals_eventcv(tmp_path: Path):
    words, want = generated(seed=1)
    assert (np.diff(want["t"]) >= 0).all() and want["t"][-1] - want["t"][0] > 3 << 24, "several wraps"
    assert set(np.unique(want["p"])) == {0, 1}
    path = write_raw(tmp_path / "gen.raw", words)
    got = ours(path)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got, eventcv_events(path))
    ev, size = read_events(path)
    assert size == (1280, 720)
    np.testing.assert_array_equal(ev, want)


def test_a_generated_file_equals_faery_where_it_is_installed(tmp_path: Path):
    faery = pytest.importorskip("faery")
    words, want = generated(seed=2, n_rows=5_000)
    path = write_raw(tmp_path / "gen.raw", words)
    theirs = np.concatenate(list(faery.events_stream_from_file(str(path), dimensions_fallback=(1280, 720))))
    got = ours(path)
    for ours_f, their_f in (("x", "x"), ("y", "y"), ("t", "t"), ("p", "on")):
        np.testing.assert_array_equal(got[ours_f], theirs[their_f].astype(np.int64))


def test_edge_words_decode_as_eventcv_decodes_them(tmp_path: Path):
    cases = [
        [y_(5), x_(1, 1), low_(7), x_(2, 0), high_(3), x_(3, 1)],  # before the first TIME_HIGH
        [high_(3), low_(1), y_(4), v8(0b101), base_(10, 1), v12(1 | 1 << 11), v8(1)],  # no VECT_BASE_X yet
        [high_(100), low_(5), y_(1), x_(1, 1), high_(99), x_(2, 1), high_(100), x_(3, 1)],  # a small fall
        [high_(4095), low_(5), y_(1), x_(1, 1), high_(10), x_(2, 1), high_(4095), x_(3, 0), high_(11), x_(4, 1)],
        [high_(4094), y_(1), x_(1, 1), high_(9), x_(2, 1), high_(4094), high_(10), x_(3, 1)],
        [high_(1), low_(10), y_(1), x_(1, 1), low_(3), x_(2, 1), high_(2), x_(3, 1)],
        [high_(1), low_(1), y_(2), 0x7000, 0xA123, 0xE123, 0xF123, x_(1, 1), low_(2), x_(2, 1)],
        [high_(5)],
    ]
    for k, words in enumerate(cases):
        path = write_raw(tmp_path / f"c{k}.raw", np.array(words))
        np.testing.assert_array_equal(ours(path), eventcv_events(path), err_msg=str([hex(w) for w in words]))
        np.testing.assert_array_equal(ours(path), numpy_decode(np.array(words)))


# Range reads and threads ---------------------------------------------------------------------

def test_range_reads_equal_filtering_the_full_read(tmp_path: Path):
    words, _ = generated(seed=3, n_rows=400_000)  # several 32 Ki-word blocks
    # A TIME_HIGH that falls back less than a wrap: times step back, so block bounds overlap.
    at = len(words) // 2
    last = int(words[:at][(words[:at] >> 12) == 0x8][-1]) & 0xFFF
    words = np.concatenate([words[:at], [high_(last // 2), low_(0), y_(3), x_(9, 1)], words[at:]]).astype("<u2")
    path = write_raw(tmp_path / "gen.raw", words)
    src = Evt3Source(path, read_raw_header(path))
    try:
        full = np.array(src.read(*INT64))
        assert len(full) == src.n_events and (np.diff(full["t"]) < 0).any()
        assert src.time_range() == (int(full["t"][0]), int(full["t"][-1]))
        rng = np.random.default_rng(0)
        lo, hi = int(full["t"].min()), int(full["t"].max())
        for _ in range(60):
            t0 = int(rng.integers(lo - 1000, hi + 1000))
            t1 = t0 + int(rng.choice([0, 1, 4096, 50_000, 1_000_000, 30_000_000]))
            keep = (full["t"] >= t0) & (full["t"] < t1)
            np.testing.assert_array_equal(src.read(t0, t1), full[keep], err_msg=f"[{t0}, {t1})")
    finally:
        src.close()


def test_same_bytes_with_one_thread_and_two(tmp_path: Path):
    words, _ = generated(seed=4, n_rows=200_000)
    path = write_raw(tmp_path / "gen.raw", words)
    code = ("import sys, hashlib; from pathlib import Path; import numpy as np; "
            "from megaevent.io.evt3 import Evt3Source; from megaevent.io.headers import read_raw_header; "
            "p = Path(sys.argv[1]); s = Evt3Source(p, read_raw_header(p)); t = s.time_range(); "
            "parts = [s.read(-2**63, 2**63 - 1), s.read(t[0] + 12345, t[0] + 9_000_000)]; "
            "print(hashlib.sha256(b''.join(np.ascontiguousarray(a).tobytes() for a in parts)).hexdigest())")
    root = Path(megaevent.__file__).resolve().parents[1]
    digests = set()
    for threads in ("1", "2"):
        env = dict(os.environ, RAYON_NUM_THREADS=threads, PYTHONPATH=str(root))
        run = subprocess.run([sys.executable, "-c", code, str(path)], env=env, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr
        digests.add(run.stdout.strip())
    assert len(digests) == 1


# Damaged files -------------------------------------------------------------------------------

def test_damaged_files_are_refused_naming_the_byte(tmp_path: Path):
    words, _ = generated(seed=5, n_rows=100)
    n = len(HEADER)
    bad = words.copy()
    bad[50] = 0x9123  # a type EVT 3.0 does not define
    with pytest.raises(RecordingError, match=rf"bad.raw: the EVT 3.0 word at byte {n + 100} has type 0x9"):
        ours(write_raw(tmp_path / "bad.raw", bad))
    past = np.concatenate([words, [base_(2040, 1), v12(1 << 9)]]).astype("<u2")  # an event at x 2049
    with pytest.raises(RecordingError, match=rf"past.raw: the EVT 3.0 vector at byte {n + 2 * len(words) + 2} has an event at x = 2049"):
        ours(write_raw(tmp_path / "past.raw", past))
    (tmp_path / "odd.raw").write_bytes(HEADER + words.tobytes()[:-1])
    with pytest.raises(TruncatedFileError, match="odd.raw: .*ends 1 byte"):
        read_events(tmp_path / "odd.raw")


def test_a_file_cut_while_open_is_an_error_not_a_short_read(tmp_path: Path):
    words, _ = generated(seed=6, n_rows=1000)
    path = write_raw(tmp_path / "cut.raw", words)
    src = Evt3Source(path, read_raw_header(path))
    try:
        with open(path, "r+b") as f:
            f.truncate(len(HEADER) + 100)
        with pytest.raises(TruncatedFileError, match="cut.raw: the file ends at byte"):
            src.read(*INT64)
    finally:
        src.close()
