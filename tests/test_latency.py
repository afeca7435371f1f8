"""``megaevent latency`` and ``megaevent.eval.latency``: per-stage timings over distinct windows."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("faiss")

from megaevent.cli import main  # noqa: E402
from megaevent.eval.latency import STAGES, LatencyError, format_table, measure  # noqa: E402
from megaevent.model import MegaEvent, SaladConfig, ViTConfig  # noqa: E402

DVXPLORER = "aedat4/tonic_sample_dvxplorer.aedat4"  # 320 x 240 stated, 590 ms: 11 complete 50 ms windows
DAVIS346 = "aedat4/aestream_sample_davis346.aedat4"  # 346 x 260 stated, 130 ms: 2 complete 50 ms windows


def tiny() -> MegaEvent:
    torch.manual_seed(0)
    return MegaEvent(ViTConfig(embed_dim=32, depth=2, num_heads=2), salad=SaladConfig(num_clusters=8, cluster_dim=16, token_dim=16,
                     hidden_dim=32), descriptor_dim=64, image_size=126)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("tiny")
    tiny().save(d)
    return d


def check_report(rep: dict, repeats: int) -> None:
    assert rep["repeats"] == repeats and rep["match_agreement"] == 1.0 and rep["mismatches"] == 0
    for stage in STAGES:
        s = rep["stages_ms"][stage]
        assert 0 <= s["min"] <= s["median"] <= s["p90"], (stage, s)
        assert rep["total_ms"]["median"] >= s["median"], stage
    assert rep["authors_match_ms"]["min"] <= rep["authors_match_ms"]["median"] <= rep["authors_match_ms"]["p90"]
    wins = [tuple(w) for w in rep["windows"]]
    assert len(wins) == repeats == len(set(wins))


def test_command_on_a_synthetic_stream_writes_every_stage(tmp_path: Path, ckpt: Path, capsys):
    out = tmp_path / "sub" / "out.json"
    code = main(["latency", "--checkpoint", str(ckpt), "--device", "cpu", "--gallery", "2000", "--repeats", "5",
                 "--warmup", "2", "--json", str(out), "--no-progress"])
    assert code == 0
    doc = json.loads(out.read_text())
    rep = doc["reports"]["cpu"]
    check_report(rep, 5)
    assert rep["gallery"] == 2000 and rep["warmup"] == 2 and rep["image_size"] == 126 and rep["descriptor_dim"] == 64
    assert rep["sensor_size"] == [346, 260] and rep["source"].startswith("synthetic")
    assert rep["windows"] == [[k * 50_000, (k + 1) * 50_000] for k in range(2, 7)]  # warm-ups 0 and 1 come first
    assert not list(out.parent.glob(".*"))  # no temporary left beside it
    table = capsys.readouterr().out
    assert "| read |" in table and "match (authors: torch matmul+argmax)" in table and "5/5" in table
    assert "windows" not in table.split("\n\n", 1)[1].split("|", 2)[1]  # no window list in the table


def test_command_on_a_real_recording(tmp_path: Path, ckpt: Path, events_dir: Path, capsys):
    out = tmp_path / "real.json"
    code = main(["latency", "--recording", str(events_dir / DVXPLORER), "--checkpoint", str(ckpt), "--device", "cpu",
                 "--gallery", "500", "--repeats", "8", "--warmup", "3", "--json", str(out), "--no-progress"])
    assert code == 0, capsys.readouterr().err
    rep = json.loads(out.read_text())["reports"]["cpu"]
    check_report(rep, 8)
    assert rep["sensor_size"] == [320, 240] and rep["source"].endswith("tonic_sample_dvxplorer.aedat4")
    assert rep["events_median"] > 0
    first = 1605537493718345  # the recording's first timestamp: windows tile from it
    assert all((a - first) % 50_000 == 0 and b - a == 50_000 for a, b in rep["windows"])


def test_measure_times_distinct_windows_and_formats_a_table(events_dir: Path):
    rep = measure(tiny(), recording=events_dir / DVXPLORER, gallery=300, repeats=6, warmup=5)
    assert len(set(rep.windows)) == 6 and rep.match_agreement == 1.0
    syn = measure(tiny(), gallery=300, repeats=4, warmup=1, window_us=20_000, sensor_size=(64, 48))
    assert syn.windows == [(20_000, 40_000), (40_000, 60_000), (60_000, 80_000), (80_000, 100_000)]
    assert syn.sensor_size == (64, 48)
    table = format_table([rep, syn]).splitlines()
    assert table[0].count("|") == 4 and len(table) == 2 + len(STAGES) + 3
    assert json.loads(json.dumps(rep.to_dict()))["windows"][0] == list(rep.windows[0])


def test_nonexistent_recording_exits_2_naming_it(tmp_path: Path, ckpt: Path, capsys):
    missing = tmp_path / "nope.raw"
    assert main(["latency", "--recording", str(missing), "--checkpoint", str(ckpt), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and err.startswith("megaevent latency:") and "Traceback" not in err


def test_a_recording_too_short_for_the_repeats_is_refused(ckpt: Path, events_dir: Path, capsys):
    code = main(["latency", "--recording", str(events_dir / DAVIS346), "--checkpoint", str(ckpt), "--gallery", "100",
                 "--repeats", "5", "--warmup", "2", "--device", "cpu", "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert "2 complete 50 ms window(s)" in err and "needs 7" in err and "repeats + warmup <= 2" in err
    with pytest.raises(LatencyError, match="needs 3 distinct"):
        measure(tiny(), recording=events_dir / DAVIS346, gallery=10, repeats=2, warmup=1)
    with pytest.raises(LatencyError, match="1 complete 50 ms"):  # 4407 events over 100 ms
        measure(tiny(), recording=events_dir / "prophesee_dat/ncars_obj_004397_td.dat", sensor_size=(120, 100),
                gallery=10, repeats=2, warmup=0)


@pytest.mark.parametrize("flag", [["--gallery", "0"], ["--repeats", "0"], ["--repeats", "-3"], ["--warmup", "-1"],
                                  ["--window-ms", "0"], ["--threads", "0"]])
def test_non_positive_counts_are_argparse_errors(flag, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["latency", *flag])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert flag[0] in err and "Traceback" not in err


def test_bad_checkpoint_and_bad_sensor_size_are_clear(tmp_path: Path, ckpt: Path, events_dir: Path, capsys):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a checkpoint")
    assert main(["latency", "--checkpoint", str(bad), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "cannot load checkpoint" in err and str(bad) in err and "Traceback" not in err
    assert main(["latency", "--checkpoint", str(tmp_path / "missing"), "--no-progress"]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
    code = main(["latency", "--recording", str(events_dir / DVXPLORER), "--sensor-size", "640", "480",
                 "--checkpoint", str(ckpt), "--gallery", "10", "--repeats", "1", "--device", "cpu", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "320 x 240" in err and "Traceback" not in err


def test_a_gallery_over_half_the_memory_is_refused():
    from megaevent.eval.latency import available_memory

    avail = available_memory()
    if avail is None:
        pytest.skip("this system does not report its available memory")
    rows = avail // (4 * 64) + 1  # 64-d float32 rows: one more than the whole memory holds
    with pytest.raises(LatencyError, match=rf"{rows:,} x 64 float32 descriptors takes .* more than half of the .*at most [0-9,]+ rows"):
        measure(tiny(), gallery=rows, repeats=1, warmup=0)
