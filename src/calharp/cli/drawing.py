"""``calharp measure --plot``'s pictures drawn by a process of their own.

matplotlib's import takes about 0.45 s of a fresh process, and drawing a photo's two pictures
about 0.3 s more. In a thread of the measuring process that import holds the interpreter in
turn with the measurement (each slows the other: ~0.3 s of a 10 Mpx photo's ``measure
--plot``). A :class:`Drawer` is a child process started with the command: it imports
matplotlib on the other CPU while this process measures, is sent the measured photos and
their backdrops (:func:`calharp.plot.keep_backdrop`) once they are measured, and draws them
with the same :func:`calharp.plot.plot_photo`: the same files, written atomically by the
child. Used only where a CPU is free for it (:func:`calharp._memory.other_cpu_free`); a child that
cannot start or dies leaves the pictures to this process.
"""

from __future__ import annotations

import pickle
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

__all__ = ["Drawer", "serve"]

# the child: calharp from where this process has it, then serve()
_CHILD = ("import sys; sys.path.insert(0, sys.argv[1]); "
          "from calharp.cli.drawing import serve; serve()")


class Drawer:
    """A child process that imports matplotlib now and draws the pictures :meth:`draw` sends.

    Use it as a context manager: a child still running when it is left (an error, Ctrl-C,
    SIGTERM in this process) is ended.
    """

    def __init__(self) -> None:
        root = str(Path(__file__).resolve().parents[2])
        self.proc: subprocess.Popen[bytes] | None = subprocess.Popen(
            [sys.executable, "-c", _CHILD, root], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE)

    def __enter__(self) -> Drawer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """End the child if it still runs (nothing sent, or this process is interrupted)."""
        p, self.proc = self.proc, None
        if p is not None and p.poll() is None:
            p.kill()
            p.wait()

    def draw(self, jobs: Sequence[tuple[Any, Any, dict[str, Any]]]
             ) -> tuple[list[str | None], list[str]] | None:
        """Draw ``(image_result, backdrop, keywords of plot_photo)`` for each job in the child.

        Returns
        -------
        (list of str or None, list of str) or None
            Per job its error (the message of an :class:`calharp.io.InputError`, in the
            command line's words) or None, and the warnings the drawing gave; None when the
            child could not draw them (it did not start, died, or answered nothing): the
            caller then draws them itself.
        """
        p, self.proc = self.proc, None
        if p is None:
            return None
        try:
            sent = pickle.dumps(list(jobs), protocol=pickle.HIGHEST_PROTOCOL)
            out, _ = p.communicate(sent)
        except Exception:  # noqa: BLE001 - a job that cannot be sent, a child gone
            p.kill()
            p.wait()
            return None
        if p.returncode != 0:
            return None
        try:
            errors, said = pickle.loads(out)
        except Exception:  # noqa: BLE001 - whatever it answered, it did not draw them
            return None
        return list(errors), list(said)


def serve() -> NoReturn:
    """The child's side of :class:`Drawer`: import matplotlib, read the jobs from standard
    input, draw each, answer on standard output, and end (status 0 once it answered)."""
    import os
    import warnings

    from ..io import InputError
    from ..plot import plot_photo, preload
    from .options import words

    preload(without_3d=True).join()  # matplotlib, while the parent measures

    jobs = pickle.load(sys.stdin.buffer)
    errors: list[str | None] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for image_result, backdrop, kw in jobs:
            try:
                plot_photo(image_result, backdrop=backdrop, **kw)
                errors.append(None)
            except InputError as exc:
                errors.append(words(exc))
    said = [" ".join(str(w.message).split()) for w in caught]
    sys.stdout.buffer.write(pickle.dumps((errors, said), protocol=pickle.HIGHEST_PROTOCOL))
    sys.stdout.buffer.flush()
    # the pictures are written (atomically, closed): no finalisation of matplotlib's modules
    # for the parent to wait for (~0.1 s)
    os._exit(0)
