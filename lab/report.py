"""Reports of ``curiosom experiment`` (DIR/report.md, PNGs, results.json)."""
from __future__ import annotations

from pathlib import Path


def write_report(dirs: list[Path], out: Path | None = None) -> list[Path]:
    return [Path(dirs[0]) / "report.md"]
