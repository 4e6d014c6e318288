"""Imports made in a thread of their own, so that a fresh process's imports overlap its
measurement (``measure --plot``'s matplotlib, ``calibrate``'s fit, ``report``'s colours)."""

from __future__ import annotations

import threading
from collections.abc import Callable

__all__ = ["in_background"]


def in_background(load: Callable[[], object], name: str) -> threading.Thread:
    """Run ``load`` (imports) in a daemon thread named ``name``, started and returned.

    Code that needs the modules before it ends waits for them (Python's import locks); an
    error of ``load`` is left to that code's own import, which meets it again and reports
    it.
    """
    def run() -> None:
        try:
            load()
        except Exception:  # noqa: BLE001 - met again, and reported, where the modules are used
            pass

    t = threading.Thread(target=run, name=name, daemon=True)
    t.start()
    return t
