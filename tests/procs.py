"""The process tree on Linux, read from /proc: for the tests (tests/test_paths_safety.py) and the
probe (benchmarks/probe_paths.py) that check an interrupted batch leaves no worker behind."""

from __future__ import annotations

from pathlib import Path


def _stat_after_name(pid: int | str) -> list[str]:
    """The fields of /proc/PID/stat after the command's name (which may hold spaces and ')'):
    the state first, then the parent's pid."""
    return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()


def descendants(pid: int) -> set[int]:
    """Every process below `pid` (children, their children, ...)."""
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int(_stat_after_name(d.name)[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    out, todo = set(), [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def alive(pid: int) -> bool:
    """Whether `pid` runs (a zombie, ended and not yet reaped, does not)."""
    try:
        return _stat_after_name(pid)[0] != "Z"
    except OSError:
        return False
