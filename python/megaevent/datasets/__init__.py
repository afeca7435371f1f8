"""Dataset adapters: downloaded copies of the evaluation datasets as window sets with positions.

``open_dataset(root, name)`` returns an adapter whose ``window_sets()`` are the traverses,
sessions or splits (windows of recordings, each with a UTM position) and whose ``pairs()`` are
the reference/query protocols of ``docs/protocols.md``. ``name`` is ``brisbane``, ``nsavp``, ``nyc``,
``springfield`` or ``generic`` (a folder of recordings plus a CSV of positions); ``auto`` picks
by the files present (every release layout of :data:`LAYOUTS`). A missing or misnamed file raises
:class:`DatasetFileError` naming the file and where it was expected; :func:`selection_options`
turns the command line's ``--sets``, ``--sessions``, ``--sweeps``, ``--camera``, ``--clock`` and
``--clock-offsets`` into adapter keywords.
"""

from __future__ import annotations

import fnmatch

from pathlib import Path
from typing import Any, Dict, Optional, Sequence, Type, Union

from .base import Dataset, DatasetFileError, DatasetOptionError, Pair, RecordingRef, WindowSet
from .brisbane import Brisbane
from .generic import Generic
from .nsavp import Nsavp
from .nyc import Nyc
from .springfield import Springfield

ADAPTERS: Dict[str, Type[Dataset]] = {"brisbane": Brisbane, "nsavp": Nsavp, "nyc": Nyc, "springfield": Springfield, "generic": Generic}


def detect(root: Union[str, Path]) -> str:
    """The adapter name a folder's files point to (``DatasetFileError`` when none fits)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetFileError(f"dataset folder {root} does not exist")
    if any((r / "database").is_dir() and (r / "queries").is_dir() for r in (root, root / "raw")):
        return "springfield"  # the dataset's layout, or Event-LAB's raw/ folder
    if (root / "positions.csv").is_file():
        return "generic"
    names = [p.name for p in root.rglob("*")]  # one walk of the tree

    def has(*patterns: str) -> bool:
        return any(fnmatch.fnmatchcase(n, pat) for pat in patterns for n in names)

    if root.name.startswith("sensor_data_") or has("GPS_data_*.csv", "sensor_data_*"):
        return "nyc"
    if has("*_dvxplorer_*.h5", "*_applanix.h5", "*_ground_truth.h5", "*_ground_truth.hdf5"):
        return "nsavp"
    if has("dvs_vpr_*", "*_concat.nmea", "*_ground_truth.nmea"):
        return "brisbane"
    raise DatasetFileError(f"cannot tell which dataset {root} holds: no database/+queries/ or raw/database/+raw/queries/ (Springfield), "
                           "positions.csv (generic), GPS_data_*.csv or sensor_data_* (NYC), *_dvxplorer_*.h5, *_applanix.h5 or "
                           "*_ground_truth.h5 (NSAVP), dvs_vpr_*, *_concat.nmea or *_ground_truth.nmea (Brisbane) below it")


#: What each adapter reads for the selections of ``megaevent frames`` / ``megaevent eval``: the
#: keyword ``--sets`` becomes (None: the sets are filtered after they are built) and the options
#: that apply to it.
SELECTIONS: Dict[str, Dict[str, Any]] = {
    "brisbane": {"sets": "traverses", "options": ("clock", "offsets_s")},
    "nsavp": {"sets": "sequences", "options": ("camera",)},
    "nyc": {"sets": None, "options": ("sessions",)},
    "springfield": {"sets": None, "options": ("sweeps",)},
    "generic": {"sets": None, "options": ()},
}
OPTION_FLAGS = {"clock": "--clock", "offsets_s": "--clock-offsets", "camera": "--camera", "sessions": "--sessions", "sweeps": "--sweeps"}


#: The layouts each adapter reads and how a user picks what to read (``megaevent frames --help``).
LAYOUTS = (
    ("brisbane", "Brisbane-Event-VPR, sets = traverses sunset1, sunset2, daytime, night, morning, sunrise (default: those present; "
                 "--sets names the ones to read, only those are needed). Zenodo: dvs_vpr_<date-time>.bag + <date>_<time>-<name>_concat.nmea; "
                 "HuggingFace: dvs_vpr_<date-time>_no_hot_pixels_nobursts_denoised.parquet + dvs_vpr_<date-time>.nmea, or "
                 "dvs_vpr_<date-time>.hdf5 + _hot_pixels.txt; Event-LAB: <name>/<name>.hdf5, <name>_hot_pixels.txt, "
                 "<name>_ground_truth.nmea. --clock video (default: GPS time = first NMEA sentence + event time - the "
                 "video's first frame, the dataset's own table) or utc (the NMEA read as UTC, the MegaEvent authors' way), "
                 "--clock-offsets name=seconds,... added to the event time (their fitted offsets); the manifest records both."),
    ("nsavp", "NSAVP, sets = sequences R0_FA0, R0_FS0, ... (default: those present). nsavp_tools: <seq>/<seq>_dvxplorer_left.h5, "
              "<seq>_dvxplorer_right.h5 (--camera right), <seq>_applanix.h5; Event-LAB: <seq>/<seq>.hdf5 or .h5 and "
              "<seq>_ground_truth.h5 or .hdf5 (one camera, read as the left)."),
    ("nyc", "NYC-Event-VPR, sets = database, queries (a seeded 10 % of the places). sensor_data_<date-time>/ with "
            "GPS_data_<date-time>.csv and data_<date-time>.zip, whose .raw files are read from inside the archive (or extracted "
            ".raw files); Event-LAB: raw/<session>/events/ + hub/NYC-Event-VPR_raw_data/<session>/. --sessions picks sessions; "
            "a session without event data is skipped with a warning."),
    ("springfield", "Springfield-Event-VPR, sets = database, queries. database/<session>/, queries/query_<sweep>/<session>/ "
                    "(query_day, query_dawn, query_night), queries/query_slices.csv; Event-LAB's raw/database, raw/queries are "
                    "found from their parent. --sweeps day,dawn,night (default: day,dawn)."),
    ("generic", "any folder of recordings with positions.csv (recording, t, lat, lon or easting, northing, optional split)."),
)


def parse_offsets(text: str) -> Dict[str, float]:
    """``"sunset1=1.5,daytime=-2"`` as ``{"sunset1": 1.5, "daytime": -2.0}`` (seconds)."""
    out: Dict[str, float] = {}
    for item in (i.strip() for i in text.split(",")):
        if not item:
            continue
        name, eq, value = item.partition("=")
        try:
            if not eq or not name.strip():
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise DatasetOptionError(f"--clock-offsets: {item!r} is not NAME=SECONDS (e.g. sunset1=1.5,daytime=-2)") from None
    return out


def selection_options(name: str, sets: Optional[Sequence[str]] = None, **given: Any) -> Dict[str, Any]:
    """Adapter keywords for the selections given (``None`` values are not given): ``sets``
    becomes the adapter's traverses or sequences where it has them; an option the adapter
    does not take is a :class:`DatasetOptionError` naming the datasets it applies to."""
    sel = SELECTIONS[name]
    kw: Dict[str, Any] = {}
    for key, value in given.items():
        if value is None:
            continue
        if key not in sel["options"]:
            users = [n for n, s in SELECTIONS.items() if key in s["options"]]
            raise DatasetOptionError(f"{OPTION_FLAGS.get(key, key)} applies to the {' and '.join(users)} dataset(s), not {name}")
        kw[key] = list(value) if isinstance(value, (list, tuple)) else value
    if name == "brisbane":
        from .brisbane import TRAVERSES

        for flag, names in (("--sets", sets or []), ("--clock-offsets", kw.get("offsets_s", {}))):
            unknown = [s for s in names if s not in TRAVERSES]
            if unknown:
                raise DatasetOptionError(f"{flag}: unknown Brisbane traverse(s) {unknown}; the six are {list(TRAVERSES)}")
    if sets is not None and sel["sets"] is not None:
        kw[sel["sets"]] = list(sets)
    return kw


def open_dataset(root: Union[str, Path], name: str = "auto", **options: Any) -> Dataset:
    name = detect(root) if name == "auto" else name
    if name not in ADAPTERS:
        raise ValueError(f"unknown dataset {name!r}; choose one of {sorted(ADAPTERS)} or 'auto'")
    return ADAPTERS[name](Path(root), **options)


__all__ = ["ADAPTERS", "LAYOUTS", "Brisbane", "Dataset", "DatasetFileError", "DatasetOptionError", "SELECTIONS", "parse_offsets", "selection_options", "Generic", "Nsavp", "Nyc", "Pair", "RecordingRef",
           "Springfield", "WindowSet", "detect", "open_dataset"]
