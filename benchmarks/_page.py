"""What the benchmark scripts that make a markdown page share."""

from __future__ import annotations

from pathlib import Path

from rich.console import Console


def emit(lines: list[str], write: str | None, console: Console) -> None:
    """Prints the page's markdown lines and, with a path, writes them there."""
    text = "\n".join(lines)
    print(text)
    if write:
        Path(write).write_text(text)
        console.print(f"wrote {write}")
