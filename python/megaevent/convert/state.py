"""The settings file of a destination (``.megaevent-convert.json``): the settings it was converted
with, and the bookkeeping of an overwrite in progress."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any, Dict, Optional, Tuple

from .destination import _temp_beside
from .settings import ConvertError, Settings

SETTINGS_FILE = ".megaevent-convert.json"


def _read_settings(path: Path) -> Optional[Dict[str, Any]]:
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        data["settings"]  # noqa: B018 (must be there)
        return data
    except (ValueError, KeyError, TypeError) as e:
        raise ConvertError(f"{path} is unreadable ({e}); remove it or use --overwrite") from e
    except OSError as e:
        raise ConvertError(f"{path}: cannot read: {e.strerror or e}") from e


def _write_settings(dst: Path, data: Dict[str, Any]) -> None:
    path = dst / SETTINGS_FILE
    tmp = _temp_beside(path)
    try:
        tmp.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
        os.replace(tmp, path)
    except OSError as e:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise ConvertError(f"{path}: cannot write: {e.strerror or e}") from e


def _full_settings(settings: Settings) -> Dict[str, Any]:
    d = dataclasses.asdict(settings)
    d["size"] = list(settings.size) if settings.size is not None else None
    return d


def _check_settings(dst: Path, settings: Settings, overwrite: bool) -> Optional[str]:
    """Refuses a destination converted with other settings (unless ``overwrite``) and records
    these settings. Returns the id of the overwrite in progress, if any: an ``overwrite`` run
    records one (``"overwrite"`` in the settings file) before it replaces any output, and it stays
    until every output of the destination has been replaced, so that a run after an interrupted
    overwrite knows that the outputs not yet replaced are stale (the manifest records which were
    replaced, tagged with the id)."""
    path = dst / SETTINGS_FILE
    old = _read_settings(path) if not overwrite else _read_settings_lenient(path)
    new = settings.record()
    if not overwrite:
        if old is None:
            try:
                dst.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise ConvertError(f"{dst}: cannot create the folder: {e.strerror or e}") from e
            _write_settings(dst, {"megaevent_convert": 1, "settings": new})
            return None
        if old["settings"] != new:
            prev = old["settings"]
            diff = ", ".join(f"{k}: {prev.get(k)!r} -> {new.get(k)!r}" for k in sorted(set(prev) | set(new)) if prev.get(k) != new.get(k))
            raise ConvertError(f"{dst} was converted with other settings ({diff}); use another destination or --overwrite")
        ow = old.get("overwrite")
        return ow.get("id") if isinstance(ow, dict) else None
    # Overwriting: continue an overwrite in progress with the very same settings (its outputs are
    # byte-identical to what this run would write), else start a new one.
    ow = old.get("overwrite") if old is not None else None
    if isinstance(ow, dict) and old is not None and old.get("settings") == new and ow.get("full") == _full_settings(settings) and ow.get("id"):
        return str(ow["id"])
    try:
        dst.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConvertError(f"{dst}: cannot create the folder: {e.strerror or e}") from e
    ow_id = os.urandom(8).hex()
    _write_settings(dst, {"megaevent_convert": 1, "settings": new, "overwrite": {"id": ow_id, "full": _full_settings(settings), "done": []}})
    return ow_id


def _read_settings_lenient(path: Path) -> Optional[Dict[str, Any]]:
    """The settings file, or None where it is missing or unreadable (``overwrite`` replaces it)."""
    try:
        return _read_settings(path)
    except ConvertError:
        return None


def _finish_overwrite(dst: Path, ow_id: str, shard: Tuple[int, int]) -> bool:
    """Records that this shard has replaced all its outputs; ends the overwrite (removes the
    marker) once the shards of one split have all done so. Returns whether it ended."""
    path = dst / SETTINGS_FILE
    data = _read_settings_lenient(path)
    if data is None:
        return False
    ow = data.get("overwrite")
    if not isinstance(ow, dict) or ow.get("id") != ow_id:
        return not isinstance(ow, dict)  # ended by another shard, or another overwrite began
    k, n = shard
    done = {str(x) for x in ow.get("done", [])} | {f"{k}/{n}"}
    if all(f"{i}/{n}" in done for i in range(n)):
        del data["overwrite"]
        ended = True
    else:
        ow["done"] = sorted(done)
        ended = False
    _write_settings(dst, data)
    return ended
