"""What the benchmark scripts that make a markdown page share: printing and writing the
page, and growing a resumable training run to a step budget."""

from __future__ import annotations

from pathlib import Path

from rich.console import Console

from policysearch import bench
from policysearch.run import TrainConfig


def _gap(section: list[str]) -> list[str]:
    """The blank line a section needs before the heading that follows it."""
    return [] if section and section[-1] == "" else [""]


def replace_section(path: Path, section: list[str], heading: str, before: str | None = None) -> None:
    """Puts `section` (its first line a heading starting with `heading`) in place of that
    section of the markdown file at path: up to the next heading of the same or a higher level
    ('## ' ends a '## ' section, and so does '# '). A file without it gets the section just
    before the first line starting with `before`, or at its end."""
    lines = path.read_text().splitlines()
    bounds = _bounds(lines, heading)
    if bounds is None:
        at = next((i for i, line in enumerate(lines) if before and line.startswith(before)), None)
        if at is None:
            lines += [""] + section
        else:
            lines[at:at] = section + _gap(section)
    else:
        start, end = bounds
        lines[start:end] = section + (_gap(section) if end < len(lines) else [])
    path.write_text("\n".join(lines).rstrip("\n") + "\n")


def _bounds(lines: list[str], heading: str) -> tuple[int, int] | None:
    """The line range [start, end) of the section whose heading starts with `heading`: up to the
    next heading of the same or a higher level ('## ' ends a '## ' section, and so does '# ');
    None where there is no such heading."""
    level = len(heading) - len(heading.lstrip("#"))
    ends = tuple("#" * k + " " for k in range(1, level + 1))
    start = next((i for i, line in enumerate(lines) if line.startswith(heading)), None)
    if start is None:
        return None
    return start, next((i for i in range(start + 1, len(lines)) if lines[i].startswith(ends)), len(lines))


def section_of(path: Path, heading: str) -> list[str] | None:
    """The lines of the markdown file's section whose heading starts with `heading` (up to the
    next heading of the same or a higher level), or None where the file or the section is missing."""
    if not path.is_file():
        return None
    lines = path.read_text().splitlines()
    bounds = _bounds(lines, heading)
    if bounds is None:
        return None
    section = lines[slice(*bounds)]
    while section and not section[-1].strip():
        section.pop()
    return section


def emit(lines: list[str], write: str | None, console: Console) -> None:
    """Prints the page's markdown lines and, with a path, writes them there."""
    text = "\n".join(lines)
    print(text)
    if write:
        Path(write).write_text(text)
        console.print(f"wrote {write}")


def train_to_steps(task: str, algo_config, seed: int, out: Path, steps: int, chunk: int | None = None) -> list[dict]:
    """A trpo run in `out` grown to at least `steps` environment steps (`bench.grow`, at most
    `chunk` iterations at a time); returns its metrics rows. A run that already has them is
    read, not trained."""
    return bench.grow(TrainConfig(task=task, algo="trpo", iterations=1, seed=seed, out=out, algo_config=algo_config),
                      steps, "env_steps", chunk)
