"""What a conversion did (:class:`Summary`), as the CLI reports it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple


def _duration(seconds: float) -> str:
    """``12.3 s``, or ``45.6 ms`` below a second (where ``0.0 s`` would say nothing)."""
    return f"{seconds:.1f} s" if seconds >= 1 else f"{seconds * 1e3:.3g} ms"


@dataclass
class Summary:
    """What a run did. ``failed`` counts images that could not be converted (see the manifest)."""

    planned: int = 0
    converted: int = 0
    skipped: int = 0
    failed: int = 0
    events: int = 0
    seconds: float = 0.0
    interrupted: bool = False
    overwriting: bool = False  # an overwrite is still in progress (some outputs have the previous settings)
    stale: int = 0  # outputs of this shard not yet replaced by the overwrite in progress
    notes: List[str] = field(default_factory=list)  # what the walk skipped (links that loop)
    manifest: Optional[Path] = None
    failures: List[Tuple[str, str]] = field(default_factory=list)
    stage_seconds: Dict[str, float] = field(default_factory=dict)
    stage_cpu_seconds: Dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.failed == 0 and not self.interrupted

    @property
    def images_per_second(self) -> float:
        return self.converted / self.seconds if self.seconds > 0 else 0.0

    def exit_code(self) -> int:
        """0 when every image is converted, 1 when some failed, 130 when interrupted."""
        return 130 if self.interrupted else (1 if self.failed else 0)

    def describe(self) -> str:
        lines = [
            f"{self.converted:,} converted, {self.skipped:,} already done, {self.failed:,} failed "
            f"of {self.planned:,} images in {_duration(self.seconds)} ({self.images_per_second:,.0f} images/s)"
            + (f", {self.events:,} events" if self.events else "")
        ]
        if self.interrupted and self.overwriting:
            lines.append(
                f"interrupted: {self.stale:,} outputs still have the previous settings; rerun the same command "
                "(with or without --overwrite) to finish replacing them"
            )
        elif self.interrupted:
            lines.append("interrupted: rerun the same command to finish")
        elif self.overwriting and self.stale:
            lines.append(f"{self.stale:,} outputs still have the previous settings (their images failed); a rerun retries them")
        for note in self.notes[:10]:
            lines.append(f"  note: {note}")
        if len(self.notes) > 10:
            lines.append(f"  ... and {len(self.notes) - 10:,} more notes")
        for source, reason in self.failures[:10]:
            lines.append(f"  failed: {source}: {reason}")
        if len(self.failures) > 10:
            lines.append(f"  ... and {len(self.failures) - 10:,} more")
        if self.manifest is not None:
            lines.append(f"manifest: {self.manifest}")
        return "\n".join(lines)
