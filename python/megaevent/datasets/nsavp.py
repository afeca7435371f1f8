"""NSAVP (Carmichael et al. 2024): stereo DVXplorer event cameras on a car, Applanix poses.

Layouts read (files anywhere below the root):

- ``nsavp_tools``' (the dataset's own): a folder per sequence with ``<seq>_dvxplorer_left.h5`` and
  ``<seq>_dvxplorer_right.h5`` (``/events`` with ``x_coordinates, y_coordinates, timestamps`` in
  TAI ns, ``polarities``; ``width``/``height`` attributes) and ``<seq>_applanix.h5`` with
  ``/pose_base_link/{positions (ECEF m), timestamps (TAI ns)}``;
- Event-LAB's (the MegaEvent authors' code): ``<seq>/<seq>.hdf5`` (or ``.h5``) with the same
  ``/events`` and ``<seq>_ground_truth.h5`` (or ``.hdf5``) with the same ``/pose_base_link``. It
  holds one camera, read as the left: with ``camera="right"`` only ``nsavp_tools``' right file is.

Events and poses share TAI, so no clock offset. ``sequences`` picks any sequence (``R0_FA0``,
``R0_FN0``, ...); by default every sequence whose event file of ``camera`` is present. Protocol
(``docs/protocols.md``): reference ``R0_FS0`` against query ``R0_FA0``, and ``R0_RS0`` against ``R0_RA0``
(640 x 480), the pairs whose sequences are read; every 50 ms window the poses cover.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from ..gps import Clock, TimeConvention, read_nsavp_poses
from .base import Dataset, DatasetFileError, Pair, RecordingRef, WindowSet, assemble, find_file, shared_zone, tile

PROTOCOL: Tuple[Tuple[str, str], ...] = (("R0_FS0", "R0_FA0"), ("R0_RS0", "R0_RA0"))
SENSOR_SIZE = (640, 480)
_OWN = re.compile(r"^(?P<seq>.+)_dvxplorer_(?P<cam>left|right)\.h5$")


class Nsavp(Dataset):
    name = "NSAVP"
    sensor_size = SENSOR_SIZE

    def __init__(self, root: Path, pairs: Optional[Sequence[Tuple[str, str]]] = None, *, sequences: Optional[Sequence[str]] = None,
                 camera: str = "left", window_us: int = 50_000, stride_us: Optional[int] = None, convention: TimeConvention = "centre",
                 max_gap_us: Optional[float] = None) -> None:
        super().__init__(root)
        if camera not in ("left", "right"):
            raise ValueError(f"camera must be 'left' or 'right', got {camera!r}")
        self.camera, self.window_us, self.stride_us, self.convention, self.max_gap_us = camera, window_us, stride_us, convention, max_gap_us
        self.protocol = tuple(tuple(p) for p in (PROTOCOL if pairs is None else pairs))
        if sequences is not None:
            self.wanted: Optional[List[str]] = list(dict.fromkeys(sequences))
        elif pairs is not None:
            self.wanted = list(dict.fromkeys(s for pair in self.protocol for s in pair))
        else:
            self.wanted = None  # every sequence present

    def present(self) -> List[str]:
        """The sequences whose event file of the chosen camera is below the root, sorted."""
        found = set()
        for p in self.root.rglob("*.h5"):
            m = _OWN.match(p.name)
            if m and m.group("cam") == self.camera:
                found.add(m.group("seq"))
        if self.camera == "left":  # Event-LAB: <seq>/<seq>.hdf5|.h5
            for p in list(self.root.rglob("*.hdf5")) + list(self.root.rglob("*.h5")):
                if p.stem == p.parent.name and not _OWN.match(p.name):
                    found.add(p.stem)
        return sorted(found)

    def sequences(self) -> List[str]:
        if self.wanted is not None:
            return self.wanted
        seqs = self.present()
        if not seqs:
            raise DatasetFileError(f"{self.name}: no sequence's {self.camera} event file below {self.root}: expected "
                                   f"<seq>_dvxplorer_{self.camera}.h5" + (" or <seq>/<seq>.hdf5 (Event-LAB)" if self.camera == "left" else ""))
        return seqs

    def files(self, seq: str) -> Dict[str, Path]:
        names = [f"{seq}_dvxplorer_{self.camera}.h5"] + ([f"{seq}.hdf5", f"{seq}.h5"] if self.camera == "left" else [])
        return {"events": find_file(self.root, names, self.name, f"the {self.camera} event file of {seq}"),
                "poses": find_file(self.root, [f"{seq}_applanix.h5", f"{seq}_ground_truth.h5", f"{seq}_ground_truth.hdf5"], self.name,
                                   f"the Applanix pose file of {seq}")}

    def _build(self) -> Dict[str, WindowSet]:
        seqs = self.sequences()
        files = {s: self.files(s) for s in seqs}
        zone, tracks = shared_zone([read_nsavp_poses(files[s]["poses"]) for s in seqs])
        sets: Dict[str, WindowSet] = {}
        for seq, track in zip(seqs, tracks):
            ref = RecordingRef(files[seq]["events"], seq, SENSOR_SIZE, {"hdf5_layout": "nsavp"})
            with ref.open() as rec:
                rng = rec.time_range()
            first, last = (None, None) if rng is None else rng
            part = tile(0, first, last, self.window_us, self.stride_us, track, Clock(), self.convention, max_gap_us=self.max_gap_us)
            sets[seq] = assemble(seq, [ref], [part], zone, self.convention,
                                 {"camera": self.camera, "events_file": files[seq]["events"].name, "poses_file": files[seq]["poses"].name})
        return sets

    def pairs(self) -> List[Pair]:
        sets = self.window_sets()
        return [Pair(f"{r}-vs-{q}", sets[r], sets[q]) for r, q in self.protocol if r in sets and q in sets]
