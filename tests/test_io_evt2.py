"""EVT 2.0 is decoded by the Rust core: event for event equal to a plain NumPy decoder written
here and to eventcv's reader, for whole files and for range reads that skip indexed blocks."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from megaevent import _core, frames
from megaevent._columns import event_spec
from megaevent.io import RecordingError, UnsortedEventsError, open_recording, read_events
from megaevent.io.evt2 import Evt2Source
from megaevent.io.headers import read_raw_header
from megaevent.io.sources import open_source

HEADER = b"% evt 2.0\n% geometry 640x480\n"
BLOCK = 1 << 16  # words per block of the core's index


def cd(on, t_low, x, y):
    return (np.uint32(on) << 28) | (np.uint32(t_low) << 22) | (np.uint32(x) << 11) | np.uint32(y)


def time_high(h):
    return np.uint32(8 << 28) | np.uint32(h)


def decode(words: np.ndarray) -> np.ndarray:
    """The reference: EVT 2.0 words to (x, y, t, p), in NumPy. Events before the first
    TIME_HIGH have no time and are dropped, as eventcv drops them."""
    typ = words >> 28
    is_high = typ == 8
    last = np.maximum.accumulate(np.where(is_high, np.arange(len(words)), -1))
    high = np.where(last >= 0, (words[np.maximum(last, 0)] & 0x0FFFFFFF).astype(np.int64), 0)
    ev = (typ <= 1) & (last >= 0)
    out = np.zeros(int(ev.sum()), [("x", "<u2"), ("y", "<u2"), ("t", "<i8"), ("p", "i1")])
    out["x"], out["y"] = (words[ev] >> 11) & 0x7FF, words[ev] & 0x7FF
    out["t"] = (high[ev] << 6) | ((words[ev] >> 22) & 63)
    out["p"] = typ[ev]
    return out


def stream(n_words: int, seed: int = 0) -> np.ndarray:
    """Words of a stream: events, with triggers, OTHERS and CONTINUED words among them, a
    TIME_HIGH every 40 words (stepping 1 to 3) and events before the first TIME_HIGH (dropped)."""
    rng = np.random.default_rng(seed)
    words = cd(rng.random(n_words) < 0.5, rng.integers(0, 64, n_words), rng.integers(0, 640, n_words), rng.integers(0, 480, n_words))
    other = rng.choice(n_words, n_words // 50, replace=False)
    words[other] = rng.choice(np.array([0xA0000001, 0xE0000000, 0xF0000123], np.uint32), len(other))
    at = np.arange(3, n_words, 40)
    words[at] = time_high(1000 + np.cumsum(rng.integers(1, 4, len(at))))
    return words


def sorted_stream(n_words: int, seed: int = 0) -> np.ndarray:
    """``stream`` with each period's low time bits made non-decreasing, so the stream is sorted."""
    words = stream(n_words, seed)
    typ = words >> 28
    ev = np.flatnonzero(typ <= 1)
    period = np.cumsum(typ == 8)[ev]
    low = (words[ev] >> 22) & 63
    keyed = np.lexsort((low, period))
    words[ev] = (words[ev] & ~np.uint32(63 << 22)) | (low[keyed] << 22)
    return words


def write(path: Path, words: np.ndarray, header: bytes = HEADER) -> Path:
    path.write_bytes(header + words.astype("<u4").tobytes())
    return path


def test_a_whole_file_equals_the_numpy_decoder(tmp_path: Path):
    words = sorted_stream(3 * BLOCK + 777)
    src = open_source(write(tmp_path / "s.raw", words))
    assert isinstance(src, Evt2Source)
    want = decode(words)
    assert src.n_events == len(want) and src.time_range() == (int(want["t"][0]), int(want["t"][-1]))
    np.testing.assert_array_equal(src.read(-(1 << 63), (1 << 63) - 1), want)
    assert (words[:3] >> 28 <= 1).all() and len(want) == int((words[3:] >> 28 <= 1).sum()), "3 events before the first TIME_HIGH are dropped"
    # Bounds past int64 on both sides are an empty read, not an overflow.
    assert len(src.read(-(1 << 80), -(1 << 70))) == len(src.read(1 << 70, 1 << 80)) == 0


def test_range_reads_equal_the_numpy_decoder_filtered_by_time(tmp_path: Path):
    words = sorted_stream(4 * BLOCK + 5)
    want = decode(words)
    t = want["t"]
    src = open_source(write(tmp_path / "s.raw", words))
    rng = np.random.default_rng(1)
    # Short reads inside a block, reads across block edges, and reads of several whole blocks
    # (whose counts the index gives without decoding them).
    for width in [1, 64, 65, 3_000, 100_000, 1_000_000]:
        for t0 in rng.integers(int(t[0]) - 100, int(t[-1]) + 100, 25):
            got = src.read(int(t0), int(t0) + width)
            np.testing.assert_array_equal(got, want[(t >= t0) & (t < t0 + width)])
    # Bounds at and around the TIME_HIGH in effect where each block starts, where the index
    # decides which blocks to skip, count or decode.
    at = np.flatnonzero(words >> 28 == 8)
    highs = [0] + [int(words[at[np.searchsorted(at, b * BLOCK) - 1]]) & 0x0FFFFFFF for b in range(1, 5)]
    edges = sorted({(h << 6) + d for h in highs for d in (-65, -64, -1, 0, 1, 63, 64, 65)})
    for i, t0 in enumerate(edges):
        for t1 in edges[i + 1:]:
            np.testing.assert_array_equal(src.read(t0, t1), want[(t >= t0) & (t < t1)], err_msg=f"[{t0}, {t1})")


def test_an_unsorted_time_high_is_decoded_exactly_then_refused_by_the_recording(tmp_path: Path):
    words = sorted_stream(2 * BLOCK + 100)
    words[BLOCK + 10] = time_high(5)  # back in time, in the second block
    want = decode(words)
    path = write(tmp_path / "back.raw", words)
    src = open_source(path)
    for t0, t1 in [(5 << 6, 6 << 6), (0, 1 << 40), (int(want["t"][-1]) - 500, int(want["t"][-1]) + 1)]:
        t = want["t"]
        np.testing.assert_array_equal(src.read(t0, t1), want[(t >= t0) & (t < t1)])
    with pytest.raises(UnsortedEventsError, match="back.raw"):
        read_events(path)


def test_a_header_only_file_has_no_events(tmp_path: Path):
    src = open_source(write(tmp_path / "empty.raw", np.zeros(0, np.uint32)))
    assert (src.n_events, src.time_range(), len(src.read(0, 1 << 40))) == (0, None, 0)
    with open_recording(tmp_path / "empty.raw") as rec:
        assert len(rec.render_windows(50_000)) == 0


def test_a_payload_starting_with_a_percent_byte_after_end_is_decoded_from_its_offset(tmp_path: Path):
    # 0x25 is '%': eventcv would read it as one more header line; the core starts at the payload.
    words = sorted_stream(500)
    words[0] = cd(True, 0, 0, 0x25)
    path = write(tmp_path / "pct.raw", words, HEADER + b"% end\n")
    assert path.read_bytes()[read_raw_header(path).header_bytes] == 0x25
    ev, _ = read_events(path)
    np.testing.assert_array_equal(ev, decode(words))


def test_windows_of_a_file_equal_frames_of_the_decoded_events(tmp_path: Path):
    words = sorted_stream(3 * BLOCK)
    want = decode(words)
    with open_recording(write(tmp_path / "w.raw", words)) as rec:
        got = rec.render_windows(5_000, batch_size=3)
        table = rec.windows(5_000)
    t = want["t"]
    assert len(got) == len(table) > 10
    for k, (s, e) in enumerate(table):
        np.testing.assert_array_equal(got[k], frames.accumulate(want[(t >= s) & (t < e)], (640, 480)))


def test_a_file_cut_while_open_is_an_error_not_a_crash(tmp_path: Path):
    # Reading mapped pages past a file's new end would kill the process with SIGBUS, so the
    # check runs in a child process, whose death fails the test.
    path = write(tmp_path / "cut.raw", sorted_stream(2 * BLOCK))
    code = f"""
from pathlib import Path
from megaevent.io.sources import open_source
from megaevent.io import TruncatedFileError
src = open_source(Path({str(path)!r}))
a, b = src.time_range()
assert len(src.read(a, b + 1)) == src.n_events
with open({str(path)!r}, "r+b") as f:
    f.truncate(4096)
try:
    src.read(a, b + 1)
except TruncatedFileError as exc:
    print("refused:", exc)
src.close()
try:
    src.read(a, b + 1)
except ValueError as exc:
    print("closed:", exc)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "refused:" in done.stdout and "cut while open" in done.stdout and "cut.raw" in done.stdout, done.stdout
    assert "closed: " in done.stdout and "the recording is closed" in done.stdout, done.stdout


def test_a_file_rewritten_in_place_while_open_is_an_error_not_wrong_events(tmp_path: Path):
    # The index counted the old bytes; a read of the new ones must not return short or stale records.
    words = sorted_stream(3 * BLOCK)
    path = write(tmp_path / "same.raw", words)
    fewer = words.copy()
    fewer[BLOCK:2 * BLOCK][fewer[BLOCK:2 * BLOCK] >> 28 <= 1] = 0xA0000000  # the middle block's events become triggers
    for rewritten in (fewer, sorted_stream(3 * BLOCK, seed=5)):
        with open_recording(path) as rec:
            write(path, rewritten)
            with pytest.raises(RecordingError, match=r"same.raw: the file changed since it was indexed"):
                rec.read()
        write(path, words)


def _read_block_ranges(args):
    path, k, t0, reads = args
    src = _FORKED[path]  # the parent's open source, inherited by the fork
    bad = 0
    for _ in range(reads):
        ev = src.read(t0, t0 + 64)
        bad += not (len(ev) == 63 and bool((ev["x"] == k).all()))
    return bad


_FORKED: dict = {}  # path -> source opened before the pool forks


def test_processes_forked_after_opening_read_correctly_at_once(tmp_path: Path):
    # Block k holds only x == k; parent and forked workers read at the same time through the
    # one descriptor they share, whose position a seek-then-read would race for.
    multiprocessing = pytest.importorskip("multiprocessing")
    if "fork" not in multiprocessing.get_all_start_methods():
        pytest.skip("no fork on this platform")
    n = 3 * BLOCK
    words = np.array([cd(True, 0, i // BLOCK, 1) for i in range(0, n, BLOCK)], np.uint32).repeat(BLOCK)
    words[::64] = time_high(np.arange(1, n // 64 + 1))
    path = write(tmp_path / "blocks.raw", words)
    src = open_source(path)
    _FORKED[str(path)] = src
    starts = [int((k * BLOCK // 64 + 10) << 6) for k in range(3)]
    with multiprocessing.get_context("fork").Pool(3) as pool:
        pending = pool.map_async(_read_block_ranges, [(str(path), k, starts[k], 400) for k in range(3)])
        mine = _read_block_ranges((str(path), 1, starts[1], 400))
        assert pending.get(timeout=120) == [0, 0, 0] and mine == 0
    src.close()


def test_a_read_of_part_of_a_rewritten_block_is_an_error(tmp_path: Path):
    words = sorted_stream(3 * BLOCK)
    path = write(tmp_path / "part.raw", words)
    with open_recording(path) as rec:
        t = rec.read()["t"]
        mid = int(t[len(t) // 2])
        zeroed = words.copy()
        zeroed[BLOCK:2 * BLOCK] = 0  # CD_OFF events at t_low 0, x = y = 0, under the old TIME_HIGHs
        write(path, zeroed)
        with pytest.raises(RecordingError, match="part.raw: the file changed since it was indexed"):
            rec.read(mid, mid + 64)


def test_search_sorted_and_first_unsorted_match_numpy_on_strided_fields():
    rng = np.random.default_rng(2)
    for dtype in ["<i8", "<u8", "<u4", "<i4"]:
        ev = np.zeros(300_000, [("x", "<u2"), ("y", "<u2"), ("t", dtype), ("p", "i1")])
        ev["t"] = np.sort(rng.integers(10, 10**6, len(ev)))
        spec = event_spec(ev, need_time=True)[2]
        values = rng.integers(-5, 10**6 + 5, 1000)
        np.testing.assert_array_equal(_core.search_sorted(spec, values), np.searchsorted(ev["t"], values, side="left"))
        assert _core.first_unsorted(spec) is None
        for at in [1, 65_536, 200_001]:  # inside the first slice, at a slice edge, in a later slice
            back = ev.copy()
            back["t"][at] = back["t"][at - 1] - 1
            back["t"][-1] = 0  # and a later step back
            assert _core.first_unsorted(event_spec(back, need_time=True)[2]) == at


@pytest.mark.parametrize("name", ["sparklers_evt2.raw", "expelliarmus_evt2_sample.raw"])
def test_real_samples_equal_eventcv_whole_and_by_range(events_dir: Path, name: str):
    eventcv = pytest.importorskip("eventcv")
    path = events_dir / "prophesee_evt2" / name
    src = open_source(path)
    peer = eventcv.open(str(path), sensor_size=(2048, 2048))
    first, last = src.time_range()
    assert (first, last) == tuple(int(v) for v in peer.time_span("us"))
    rng = np.random.default_rng(0)
    bounds = [(-(1 << 63), (1 << 63) - 1)] + [(int(a), int(a) + int(w)) for a, w in
                                              zip(rng.integers(first - 100, last + 100, 150), rng.choice([1, 64, 1000, 20_000, 10**6], 150))]
    for t0, t1 in bounds:
        got = src.read(t0, t1)
        rows = peer.slice(t0_us=t0, t1_us=t1).numpy()
        assert len(got) == len(rows), (t0, t1)
        for k, field in enumerate("xytp"):
            np.testing.assert_array_equal(got[field].astype(np.int64), rows[:, k].astype(np.int64), err_msg=f"{field} of [{t0}, {t1})")
