"""Dataset conversion: a folder of images to synthetic event streams (``.npz``) or event frames (PNG).

The driver walks ``src`` for ``.jpg``, ``.jpeg`` and ``.png`` files (any case; hidden files and
folders are skipped, links to folders are followed unless they loop, files that are not regular
files are recorded as failed without being opened), keeps each file's relative path and name (VPR names such as
``@utm_east@utm_north@...@.jpg`` keep their coordinates, only the extension changes), and feeds
the Rust core chunks of jobs; decoding, resizing, I2E, rendering, encoding and writing run there,
across the cores, without the GIL. Memory stays bounded: one chunk of paths and, per worker
thread, the buffers of one image.

Guarantees:

* every output appears atomically (a temporary file in the same folder, then a rename), so a
  rerun skips finished outputs and never trusts a partial one;
* after a SIGKILL, the next run removes the temporary files left in this run's output folders and
  completes the set;
* Ctrl-C (or SIGTERM) stops between images: images in flight finish, the manifest is written, the
  run reports itself interrupted;
* a corrupt, truncated, empty or unreadable image is recorded in the manifest with the reason and
  skipped, and the run's summary (and the CLI's exit status) says that some failed;
* image ``rel`` draws its I2E randomness from ``(seed, blake2b-64(rel))``, so the same image gives
  the same events whatever the sharding, resumption or worker count;
* one run at a time per destination and shard: a run holds an exclusive lock
  (``.megaevent-convert-K-of-N.lock`` in ``dst``, removed at the end) while it runs, and a second
  run of the same shard fails at once with the holder's pid (different shards still run side by side);
* a destination keeps the settings it was converted with (``.megaevent-convert.json``); resuming
  with different settings is refused rather than mixing two conversions;
* an interrupted overwrite stays recorded there (and the outputs it replaced are tagged in the
  manifest) until every output is replaced: the next run, with or without ``overwrite``,
  replaces the rest instead of trusting them.

The manifest (``manifest.jsonl``, or ``manifest-K-of-N.jsonl`` for a shard) has one JSON object
per source: ``source`` and ``output`` (relative paths), ``status`` (``ok`` or ``failed``),
``events`` (how many events the image gave, for PNG frames as for npz streams) and
``reason`` (why it failed, else null). During a run records are appended as chunks finish; at the
end the file is rewritten with one record per source.

The package, in the order its modules import each other: :mod:`.settings` (what defines the
outputs), :mod:`.plan` (discovery, names, sharding), :mod:`.destination` (outputs, temporaries,
the lock), :mod:`.state` (the settings file, overwrite bookkeeping), :mod:`.journal` (the
manifest), :mod:`.runner` and :mod:`.local` (what converts the chunks here), :mod:`.summary`,
:mod:`.progress`, :mod:`.signals`, then :mod:`.driver` (a run); :mod:`.ray` (a Ray cluster)
builds on the driver and is imported only by whoever runs on Ray.
"""

from __future__ import annotations

from .destination import lock_path, scan_outputs
from .driver import convert, sample_source
from .journal import Record
from .local import LocalRunner
from .plan import IMAGE_SUFFIXES, Job, find_images, image_index, parse_shard, plan_jobs
from .runner import BatchResult, Runner, RunnerFactory
from .settings import ConvertError, PathLike, Settings
from .state import SETTINGS_FILE
from .summary import Summary

__all__ = [
    "BatchResult", "ConvertError", "IMAGE_SUFFIXES", "Job", "LocalRunner", "PathLike", "Record", "Runner", "RunnerFactory",
    "SETTINGS_FILE", "Settings", "Summary", "convert", "find_images", "image_index", "lock_path", "parse_shard", "plan_jobs",
    "sample_source", "scan_outputs",
]
