"""A short coverage-guided fuzz run of every Rust core target (scripts/fuzz, ~10 s each).

Opt-in with ``MEGAEVENT_FUZZ=1``: the targets are built with sanitizer coverage on nightly Rust,
which takes about 15 minutes on a clean two-core machine (the runs themselves a minute), too much
for every test run. Skipped with the reason when cargo-fuzz or nightly is missing."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TARGETS = ["evt2", "decode", "codec_roundtrip", "npz_roundtrip", "i2e", "frames"]


def _skip_reason() -> str:
    if os.environ.get("MEGAEVENT_FUZZ") != "1":
        return "set MEGAEVENT_FUZZ=1 to run (builds the fuzz targets with nightly Rust: ~15 min on a clean machine)"
    if shutil.which("cargo") is None:
        return "cargo is not installed"
    probe = subprocess.run(["cargo", "+nightly", "fuzz", "--help"], capture_output=True)
    if probe.returncode != 0:
        return "cargo +nightly fuzz is not available (rustup toolchain install nightly; cargo install cargo-fuzz)"
    return ""


@pytest.mark.skipif(bool(_skip_reason()), reason=_skip_reason() or "runs")
def test_every_fuzz_target_runs_ten_seconds_without_a_finding() -> None:
    seconds = os.environ.get("MEGAEVENT_FUZZ_SECONDS", "10")
    proc = subprocess.run([str(ROOT / "scripts" / "fuzz"), "all", seconds], capture_output=True, text=True, timeout=3600)
    assert proc.returncode == 0, proc.stderr[-6000:]
    for t in TARGETS:
        m = re.search(rf"^{t}: \S+ execs=(\d+) .*cov: (\d+) ft: (\d+)", proc.stdout, re.M)
        assert m, f"no summary for {t}:\n{proc.stdout}"
        assert int(m.group(1)) > 0 and int(m.group(2)) > 0, m.group(0)
