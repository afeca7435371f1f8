"""Issue 23: what a new user met first in ``megaevent frames`` / ``convert``, the readers and the README.

Each test keeps one behaviour of the issue fixed (its item number in the comment above it); they run
the real CLI on the real sample recordings and check the README and ``--help`` against the tools.
Item 1 (``megaevent demo``) and the model items (7, 12) are tested elsewhere (test_first_use_model.py).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import megaevent
from megaevent import frames
from megaevent.cli import main
from megaevent.commands import convert as convert_cmd
from megaevent.commands import frames as frames_cmd
from megaevent.io import RecordingError, SensorSizeError, read_events
from megaevent.io.headers import PLUGIN_GEOMETRY
from megaevent.io.sources import FORMATS
from PIL import Image

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()
EVT3 = "prophesee_evt3/expelliarmus_evt3_sample.raw"  # 8.8 ms, hal_plugin_gen41_evk3, no geometry line
NCARS = "prophesee_dat/tonic_sample_ncars.dat"  # 304 x 240 by the dataset, no geometry; t 0 -> 99952


def flat(text: str) -> str:
    return " ".join(text.split())


def help_text(command: str, capsys) -> str:
    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    return capsys.readouterr().out


# --- 2: a recording shorter than one window -------------------------------------------------

def test_recording_shorter_than_one_window_is_refused_naming_what_to_pass(tmp_path: Path, events_dir: Path, capsys):
    out = tmp_path / "o"
    assert main(["frames", str(events_dir / EVT3), str(out), "--sensor-size", "1280", "720"]) == 2
    err = capsys.readouterr().err
    assert "spans 8.8 ms (first to last event), less than one 50 ms window" in err
    assert "--keep-partial" in err and "--window-ms of at most 8.8" in err and "wrote" not in err
    assert not out.exists()
    assert main(["frames", str(events_dir / EVT3), str(out), "--keep-partial"]) == 0
    assert json.loads((out / "manifest.json").read_text())["sets"][Path(EVT3).stem]["frames"] == 1


def test_manifest_counts_the_events_after_the_last_window(tmp_path: Path, events_dir: Path, capsys):
    ev, _ = read_events(events_dir / NCARS, (304, 240))
    after = int((ev["t"] >= 50_000).sum())  # one 50 ms window from t = 0; the rest is a partial window
    assert main(["frames", str(events_dir / NCARS), str(tmp_path / "o"), "--sensor-size", "304", "240"]) == 0
    assert json.loads((tmp_path / "o" / "manifest.json").read_text())["sets"][Path(NCARS).stem]["events_after_last_window"] == after
    assert f"{after:,} events after the last window" in capsys.readouterr().err
    assert main(["frames", str(events_dir / NCARS), str(tmp_path / "p"), "--sensor-size", "304", "240", "--keep-partial"]) == 0
    assert json.loads((tmp_path / "p" / "manifest.json").read_text())["sets"][Path(NCARS).stem]["events_after_last_window"] == 0
    assert "after the last window" not in capsys.readouterr().err


# --- 3: a run that wrote nothing leaves nothing ---------------------------------------------

@pytest.mark.parametrize("out_exists", [False, True])
def test_run_failing_before_its_first_frame_leaves_nothing_that_blocks_the_rerun(tmp_path: Path, events_dir: Path, capsys, out_exists):
    out = tmp_path / "o"
    if out_exists:
        out.mkdir()
        (out / "notes.txt").write_text("mine")
    wrong = ["frames", str(events_dir / EVT3), str(out), "--window-ms", "2", "--no-progress", "--sensor-size", "640", "480"]
    assert main(wrong) == 1
    err = capsys.readouterr().err
    assert err.startswith("megaevent frames: error: ") and "outside the 640 x 480 sensor" in err and "\n\n" not in err  # 10: no blank line
    if out_exists:
        assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    else:
        assert not out.exists()
    assert main(wrong[:-3]) == 0  # the corrected rerun, without --overwrite
    assert json.loads((out / "manifest.json").read_text())["sets"][Path(EVT3).stem]["frames"] == 4


# --- 4: RAW files without a geometry line ---------------------------------------------------

def test_raw_without_geometry_takes_its_plugins_sensor_and_says_so(tmp_path: Path, events_dir: Path, caplog, capsys):
    with caplog.at_level(logging.WARNING, logger="megaevent"):
        _, size = read_events(events_dir / EVT3)
    assert size == PLUGIN_GEOMETRY["hal_plugin_gen41_evk3"] == (1280, 720)
    assert "its plugin hal_plugin_gen41_evk3 is a 1280 x 720 sensor" in caplog.text
    assert main(["frames", str(events_dir / EVT3), str(tmp_path / "o"), "--window-ms", "2"]) == 0
    err = capsys.readouterr().err
    assert "note: " in err and "hal_plugin_gen41_evk3 is a 1280 x 720 sensor" in err and "pass --sensor-size W H to use another" in err
    assert json.loads((tmp_path / "o" / "manifest.json").read_text())["sensor_size"] == [1280, 720]


def test_given_sensor_size_overrides_the_plugins_and_an_unknown_plugin_needs_one(tmp_path: Path, events_dir: Path, caplog):
    with caplog.at_level(logging.WARNING, logger="megaevent"):
        _, size = read_events(events_dir / "prophesee_evt2/sparklers_evt2.raw", (700, 500))  # hal_plugin_gen3_fx3: 640 x 480
    assert size == (700, 500) and "plugin" not in caplog.text
    data = (events_dir / EVT3).read_bytes()
    (tmp_path / "other.raw").write_bytes(data.replace(b"hal_plugin_gen41_evk3", b"hal_plugin_gen99_new", 1))
    with pytest.raises(SensorSizeError, match="states no sensor size"):
        read_events(tmp_path / "other.raw")


def test_readme_documents_the_plugin_table():
    by_generation = {"gen3": (640, 480), "gen4": (1280, 720)}  # gen31 and gen41 are their revisions
    for plugin, size in PLUGIN_GEOMETRY.items():
        assert size == by_generation[plugin[len("hal_plugin_"):][:4]], plugin
    text = flat(README)
    assert "`megaevent.io.headers.PLUGIN_GEOMETRY`: `hal_plugin_gen3*`/`gen31*` 640 x 480, `hal_plugin_gen4*`/`gen41*` 1280 x 720" in text


# --- 5: --version, help text, defaults and exit codes ---------------------------------------

def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.strip() == f"megaevent {megaevent.__version__}"


@pytest.mark.parametrize("module", [frames_cmd, convert_cmd], ids=["frames", "convert"])
def test_every_option_has_help_and_shows_its_default(module):
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        assert action.help, f"{action.dest} has no help"
        if action.option_strings and action.nargs != 0:  # an option taking a value
            assert "(default:" in action.help, f"{action.option_strings[0]} shows no default: {action.help!r}"


@pytest.mark.parametrize("command", ["frames", "convert"])
def test_help_states_the_exit_codes(command, capsys):
    text = flat(help_text(command, capsys))
    assert re.search(r"Exit status: 0 [^;]+; 1 [^;]+; 2 bad arguments or paths .*130 interrupted", text), text


def test_a_bad_dataset_name_exits_like_a_bad_path(tmp_path: Path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["frames", str(tmp_path), str(tmp_path / "o"), "--dataset", "nope"])
    assert info.value.code == 2 and "invalid choice: 'nope'" in capsys.readouterr().err
    assert main(["frames", str(tmp_path / "missing"), str(tmp_path / "o")]) == 2


# --- 6: time units --------------------------------------------------------------------------

def test_text_events_need_a_time_unit_and_get_the_one_given(tmp_path: Path, capsys):
    path = tmp_path / "ev.csv"
    path.write_text("t,x,y,p\n1000,1,2,1\n2000,3,4,0\n60000,5,5,1\n")  # a 59 ms recording in µs
    with pytest.raises(RecordingError, match=r"state no time unit.*pass time_unit='s', 'ms', 'us' or 'ns'"):
        read_events(path, (8, 8))
    assert read_events(path, (8, 8), time_unit="us").events["t"].tolist() == [1000, 2000, 60000]
    assert read_events(path, (8, 8), time_unit="ms").events["t"].tolist() == [1_000_000, 2_000_000, 60_000_000]
    assert main(["frames", str(path), str(tmp_path / "o"), "--sensor-size", "8", "8"]) == 1
    assert "pass --time-unit s, ms, us or ns" in capsys.readouterr().err
    assert main(["frames", str(path), str(tmp_path / "o"), "--sensor-size", "8", "8", "--time-unit", "us", "--window-ms", "10"]) == 0
    assert json.loads((tmp_path / "o" / "manifest.json").read_text())["sets"]["ev"]["frames"] == 5


def test_a_time_unit_for_a_format_with_its_own_is_refused(tmp_path: Path, events_dir: Path, capsys):
    with pytest.raises(RecordingError, match="time_unit applies to text and HDF5 files only"):
        read_events(events_dir / NCARS, (304, 240), time_unit="ms")
    assert main(["frames", str(events_dir / NCARS), str(tmp_path / "o"), "--sensor-size", "304", "240", "--time-unit", "ms"]) == 2
    assert "--time-unit applies to text and HDF5 files" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_readme_and_help_list_every_format_the_readers_dispatch_on(tmp_path: Path, capsys):
    text = flat(help_text("frames", capsys))
    for name, exts, size, unit in FORMATS:
        assert f"| {' '.join(f'`{e}`' for e in exts)} | {name} | {size} | {unit} |" in README, name
        assert flat(f"{' '.join(exts)} {name}; size: {size}; time: {unit}") in text, name
        for ext in exts:  # a junk file of each extension reaches its reader, not the unknown-extension error
            junk = tmp_path / f"junk{ext}"
            junk.write_bytes(b"\x01junk")
            with pytest.raises((ValueError, OSError)) as err:
                read_events(junk, (8, 8), **({"time_unit": "us"} if ext in (".txt", ".csv") else {}))
            assert "unknown event file extension" not in str(err.value)


# --- 8: multi-channel PNG previews ----------------------------------------------------------

def test_histogram_png_is_scaled_to_the_percentile_and_the_layout_is_documented(tmp_path: Path, events_dir: Path, capsys):
    src = events_dir / NCARS
    assert main(["frames", str(src), str(tmp_path / "o"), "-r", "histogram", "--window-ms", "20", "--sensor-size", "304", "240",
                 "--percentile", "90"]) == 0
    assert "histogram PNGs are grey previews, channels side by side" in capsys.readouterr().err
    ev, _ = read_events(src, (304, 240))
    counts = frames.histogram(ev[(ev["t"] >= 0) & (ev["t"] < 20_000)], (304, 240)).astype(np.float64)
    scale = np.percentile(counts[counts > 0], 90)
    want = np.concatenate(list(np.clip(255 * counts / scale, 0, 255).astype(np.uint8)), axis=1)
    got = np.asarray(Image.open(tmp_path / "o" / src.stem / "000000.png"))
    np.testing.assert_array_equal(got, want)
    assert got.max() == 255 and np.median(got[got > 0]) > 100  # visible, not nearly black
    for rep, layout in frames_cmd.CHANNELS.items():
        assert flat(f"`{rep}`: {layout}") in flat(README), rep
    assert "--format npz" in README


# --- 9: error wording -----------------------------------------------------------------------

@pytest.mark.parametrize("name, data, says, not_says", [
    ("text.dat", b"1000 1 2 1\n2000 3 4 0\n", "not a Prophesee DAT file: it has no '%' header", "byte(s) into a"),
    ("text.npz", b"1000 1 2 1\n2000 3 4 0\n", "not a NumPy file", "allow_pickle"),
    ("empty.raw", b"", "the file is empty (0 bytes)", "no known encoding"),
])
def test_a_file_of_another_kind_is_named_for_what_it_is(tmp_path: Path, capsys, name, data, says, not_says):
    (tmp_path / name).write_bytes(data)
    with pytest.raises(RecordingError) as err:
        read_events(tmp_path / name, (8, 8))
    assert says in str(err.value) and not_says not in str(err.value) and str(tmp_path / name) in str(err.value)
    assert main(["frames", str(tmp_path / name), str(tmp_path / "o"), "--sensor-size", "8", "8"]) == 1
    assert says in capsys.readouterr().err


# --- 10: smaller things ---------------------------------------------------------------------

def test_default_outputs_are_git_ignored():
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    for path in ("megaevent-out/manifest.jsonl", "megaevent-demo/frame_00000.png"):
        assert subprocess.run(["git", "-C", str(REPO), "check-ignore", "-q", path]).returncode == 0, path


def test_readme_names_the_sample_cache_folder_the_code_uses(tmp_path: Path, monkeypatch):
    from megaevent.samples import default_samples

    monkeypatch.delenv("MEGAEVENT_SAMPLES", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_samples().parent == tmp_path / "megaevent"
    assert "`$XDG_CACHE_HOME/megaevent` (`~/.cache/megaevent`; `$MEGAEVENT_SAMPLES` moves it)" in flat(README)


def test_convert_reports_a_short_run_in_ms_and_refuses_a_folder_without_images(tmp_path: Path, capsys):
    from megaevent.convert.summary import _duration

    assert (_duration(0.0123), _duration(0.0), _duration(12.34)) == ("12.3 ms", "0 ms", "12.3 s")
    (tmp_path / "src").mkdir()
    Image.fromarray(np.full((40, 40, 3), 128, np.uint8)).save(tmp_path / "src" / "a.png")
    assert main(["convert", str(tmp_path / "src"), str(tmp_path / "dst"), "--size", "32"]) == 0
    assert re.search(r"of 1 images in (\d+(\.\d+)? ms|\d+\.\d s) \(", capsys.readouterr().err)
    (tmp_path / "empty" / "sub").mkdir(parents=True)
    assert main(["convert", str(tmp_path / "empty"), str(tmp_path / "dst2")]) == 2
    assert "no JPEG or PNG images in it or below it" in capsys.readouterr().err and not (tmp_path / "dst2").exists()


def test_frames_shows_no_progress_bar_off_a_terminal(tmp_path: Path, events_dir: Path, capsys):
    assert main(["frames", str(events_dir / NCARS), str(tmp_path / "o"), "--sensor-size", "304", "240", "--window-ms", "10"]) == 0
    err = capsys.readouterr().err
    assert "wrote 9 accumulate frames" in err and "frame/s" not in err and "%|" not in err


# --- 11: the core install stays free of torch; the README says how to get the CPU build -----

def test_core_install_has_no_torch_and_readme_gives_the_cpu_build():
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert not [d for d in project["dependencies"] if d.lower().startswith("torch")]
    assert re.search(r"\npip install torch torchvision --index-url https://download\.pytorch\.org/whl/cpu .*\npip install \"\.\[test\]\"",
                     README)  # the CPU build first, then the extras


def test_cli_runs_as_a_user_runs_it(tmp_path: Path, events_dir: Path):
    """The notes reach a real process's stderr (no logging set up there, no traceback)."""
    run = subprocess.run([sys.executable, "-m", "megaevent", "frames", str(events_dir / EVT3), str(tmp_path / "o"), "--window-ms", "4"],
                         capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(Path(megaevent.__file__).resolve().parents[1])})
    assert run.returncode == 0, run.stderr
    assert run.stderr.count("hal_plugin_gen41_evk3 is a 1280 x 720 sensor") == 1 and "Traceback" not in run.stderr
