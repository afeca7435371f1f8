"""Kernels in a process forked after its parent ran them, as a torch ``DataLoader`` or a
``multiprocessing`` pool forks: the child inherits the parent's worker pools but not their
threads, and used to wait for them forever on its first parallel call."""

from __future__ import annotations

import multiprocessing as mp
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from tests import reference as ref
from megaevent import _core, frames, i2e, noise
from megaevent.convert import Settings, convert
from megaevent.events import make_events
from megaevent.samples import scene

pytestmark = pytest.mark.skipif("fork" not in mp.get_all_start_methods(), reason="this platform has no fork()")

SENSOR = (1280, 720)
# Enough events on a large sensor to take every parallel path (banded counts, one thread a
# window), not the serial shortcuts of small frames.
N = 600_000


def stream(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w, h = SENSOR
    return make_events(rng.integers(0, w, N), rng.integers(0, h, N), np.sort(rng.integers(0, 200_000, N)), rng.random(N) < 0.5)


def render_all(seed: int) -> list:
    ev = stream(seed)
    windows = frames.render_windows(ev, SENSOR, 50_000)
    images = np.stack([scene(seed + i, 120, 160) for i in range(8)])
    return [
        frames.accumulate(ev, SENSOR),
        frames.render_windows(ev, SENSOR, 50_000, representation="voxel"),
        windows,
        noise.inject_noise(windows, "paper", seed=3),
        i2e.kernel(images, seed=4),
        i2e.to_frames(images, variant="saccade", seed=5),
    ]


def _child(conn, fn, args) -> None:
    try:
        conn.send((True, fn(*args)))
    except BaseException as e:  # the parent re-raises it
        conn.send((False, e))


def in_forked_child(fn, *args, timeout: float = 120.0):
    """`fn(*args)` run in a forked child: its result, or a failure if the child hangs."""
    ctx = mp.get_context("fork")
    ours, theirs = ctx.Pipe(duplex=False)
    with warnings.catch_warnings():
        # Python 3.12+ warns that forking a threaded process may deadlock: the case under test.
        warnings.simplefilter("ignore", DeprecationWarning)
        child = ctx.Process(target=_child, args=(theirs, fn, args))
        child.start()
    try:
        if not ours.poll(timeout):
            pytest.fail(f"{fn.__name__} hung for {timeout:.0f} s in a process forked after its parent ran it")
        ok, value = ours.recv()
    finally:
        child.join(10)
        if child.is_alive():
            child.kill()
            child.join()
    if not ok:
        raise value
    return value


def test_a_forked_child_renders_what_its_parent_rendered():
    mine = render_all(seed=1)  # starts the parent's worker threads
    theirs = in_forked_child(render_all, 1)
    for a, b in zip(mine, theirs):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    w, h = SENSOR
    np.testing.assert_array_equal(theirs[0], ref.accumulate(stream(1), w, h))


def render_then_fork_again(seed: int) -> bool:
    """A child that renders, forks a grandchild that renders too, and compares."""
    mine = frames.accumulate(stream(seed), SENSOR)
    theirs = in_forked_child(frames.accumulate, stream(seed), SENSOR)
    return bool(np.array_equal(mine, theirs))


def test_a_fork_of_a_forked_child_renders_too():
    frames.accumulate(stream(2), SENSOR)
    assert in_forked_child(render_then_fork_again, 2)


def convert_tree(src: str, dst: str) -> list:
    summary = convert(src, dst, Settings(size=(40, 30)), workers=2, progress=False)
    return sorted(str(p.relative_to(dst)) for p in Path(dst).rglob("*.npz")) + [summary.converted]


def test_a_forked_child_converts_with_the_worker_count_its_parent_used(tmp_path: Path):
    src = tmp_path / "src"
    src.mkdir()
    for i in range(6):
        (src / f"{i:03d}.jpg").write_bytes(_core.encode_jpeg(scene(i, 60, 80), 90))
    mine = convert_tree(str(src), str(tmp_path / "parent"))  # starts a 2-worker pool
    theirs = in_forked_child(convert_tree, str(src), str(tmp_path / "child"))
    assert theirs == mine and mine[-1] == 6
    for name in mine[:-1]:
        a, b = np.load(tmp_path / "parent" / name), np.load(tmp_path / "child" / name)
        assert a.files == b.files and all(np.array_equal(a[k], b[k]) for k in a.files)


def test_the_parent_keeps_its_own_pool_after_forking():
    before = frames.accumulate(stream(3), SENSOR)
    in_forked_child(os.getpid)
    np.testing.assert_array_equal(frames.accumulate(stream(3), SENSOR), before)


class _Frames:
    """A map-style dataset that renders each item in the DataLoader's worker processes."""

    def __len__(self) -> int:
        return 4

    def __getitem__(self, i: int):
        return frames.accumulate(stream(10 + i), SENSOR)


def test_torch_dataloader_workers_forked_after_the_parent_rendered():
    torch_data = pytest.importorskip("torch.utils.data")
    mine = np.stack([_Frames()[i] for i in range(4)])  # the parent renders first
    loader = torch_data.DataLoader(_Frames(), batch_size=2, num_workers=2, multiprocessing_context="fork", timeout=60)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        theirs = np.concatenate([batch.numpy() for batch in loader])
    np.testing.assert_array_equal(theirs, mine)
