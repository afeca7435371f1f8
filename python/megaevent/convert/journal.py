"""The manifest: records appended as chunks finish, read back on resume, compacted at the end."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Dict, List, Optional, Tuple

from .destination import _temp_beside
from .plan import Job

#: A manifest record kept in memory: (output, status, events, reason); tuples, not dicts, since
#: a resumed conversion of millions of images holds one per image.
Record = Tuple[str, str, Optional[int], Optional[str]]


def _record_json(source: str, rec: Record, overwrite: Optional[str] = None) -> str:
    output, status, events, reason = rec
    d = {"source": source, "output": output, "status": status, "events": events, "reason": reason}
    if overwrite is not None:  # converted by the overwrite in progress with this id
        d["overwrite"] = overwrite
    return json.dumps(d, ensure_ascii=False)


def _read_journal(path: Path, tags: Optional[Dict[str, str]] = None) -> Dict[str, Record]:
    """Latest record per source; a torn last line (a kill mid-write) is ignored. ``tags``
    receives the overwrite id of each latest record that has one."""
    records: Dict[str, Record] = {}
    if not path.is_file():
        return records
    with open(path, encoding="utf-8", errors="surrogateescape") as f:
        for line in f:
            try:
                r = json.loads(line)
                records[r["source"]] = (r["output"], r["status"], r.get("events"), r.get("reason"))
            except (ValueError, KeyError, TypeError):
                continue
            if tags is not None:
                tag = r.get("overwrite")
                if isinstance(tag, str):
                    tags[r["source"]] = tag
                else:
                    tags.pop(r["source"], None)
    return records


def _compact_manifest(
    path: Path,
    jobs: List[Job],
    clashes: List[Tuple[str, str, str]],
    earlier: Dict[str, Record],
    this_run: Dict[str, Record],
    existing: set,
    overwrite: Optional[str] = None,
    tagged: Optional[set] = None,
) -> None:
    """Rewrites the manifest with one record per planned source, in plan order: this run's
    record if it has one; else ``ok`` where the output already existed (with the event count of
    an earlier ``ok`` record, if any); else an earlier failure. Sources never attempted are left
    out. While the overwrite ``overwrite`` is in progress, the ``ok`` records of the sources in
    ``tagged`` (replaced by it) carry its id. Written atomically."""
    tmp = _temp_beside(path)
    with open(tmp, "w", encoding="utf-8", errors="surrogateescape") as f:
        for j in jobs:
            rec = this_run.get(j.source)
            if rec is None:
                old = earlier.get(j.source)
                if j.output in existing:
                    events = old[2] if old is not None and old[1] == "ok" and old[0] == j.output else None
                    rec = (j.output, "ok", events, None)
                elif old is not None and old[1] == "failed":
                    rec = old
                else:
                    continue
            tag = overwrite if overwrite is not None and rec[1] == "ok" and tagged is not None and j.source in tagged else None
            f.write(_record_json(j.source, rec, tag) + "\n")
        for source, _output, _reason in clashes:
            f.write(_record_json(source, this_run[source]) + "\n")
    os.replace(tmp, path)
