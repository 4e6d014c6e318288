"""calharp: measure lens distortion, and the precision of a distortion correction, with a harp.

Commands
--------
calharp measure IMAGES... [--json FILE] [--csv FILE] [--plot DIR] [--model MODEL.json]
    Detect the string edges in harp photos and report each line's straightness: the RMS
    distance of its smoothed sub-pixel edge points to their total-least-squares line.
calharp synth OUT.png --truth OUT.json [--k1 .. --angle .. --noise .. --blur ..]
    Render a synthetic harp photo through a known lens, with its true edge curves.
calharp calibrate IMAGES... -o MODEL.json [--model poly --degree 11] [--validate K]
    Fit a distortion model to the lines of several harp photos (plumb-line method).
calharp validate --model MODEL.json IMAGES...
    Straightness of photos the fit did not see, corrected by a model.
calharp undistort --model MODEL.json IMAGES... -o DIR
    Resample photos into corrected images.
calharp compare --model A --model B ... IMAGES... [--json FILE] [--plot DIR]
    Straightness of the same photos under several models, and their fields' difference.
calharp export --model MODEL.json --to opencv|colmap|mrcal|ros -o FILE
    The closest camera of another tool's lens model, with the fit's residual.
calharp chessboard IMAGES... --pattern 9x6 -o opencv.yml
    OpenCV's calibration from chessboard photos (a baseline to judge with the harp).
calharp report IMAGES...|RESULTS.json -o REPORT.html [--model MODEL.json]
    One self-contained HTML page: photos, strings, residuals, coverage, the model's field.

Run ``calharp COMMAND --help`` for the options of each command. Exit status: 0 when every photo
was processed, 1 when some failed (the others are still processed) or a result was refused,
2 for usage errors, 130 on Ctrl-C, 143 on SIGTERM, 141 when standard output was closed.
Coordinates everywhere: (0, 0) is the centre of the top-left pixel, x to the right, y down.
"""

from __future__ import annotations

import argparse
import contextvars
import importlib
import sys
from collections.abc import Callable, Sequence
from typing import Any

from .options import EXIT_FAILED, EXIT_OK, EXIT_PIPE, EXIT_USAGE, Parser, UsageError, words

__all__ = ["main", "build_parser", "COMMANDS"]

#: command name -> (module, one-line help). Each module has ``HELP``, ``add_arguments(parser)``
#: and ``run(args) -> int``; it is imported only when its command runs.
COMMANDS: dict[str, tuple[str, str]] = {
    "measure": ("calharp.cli.measure", "measure the straightness of harp strings"),
    "synth": ("calharp.cli.synth", "render a synthetic harp photo with its truth"),
    "calibrate": ("calharp.cli.calibrate", "fit a distortion model to harp photos"),
    "validate": ("calharp.cli.validate", "straightness of held-out photos under a model"),
    "undistort": ("calharp.cli.undistort", "resample photos into corrected images"),
    "compare": ("calharp.cli.compare", "straightness of several models on the same photos"),
    "export": ("calharp.cli.export", "the closest OpenCV/COLMAP/mrcal/ROS camera to a model"),
    "chessboard": ("calharp.cli.chessboard", "OpenCV calibration from chessboard photos"),
    "report": ("calharp.cli.report", "one self-contained HTML page of photos, strings, model"),
}


#: the commands that measure photos in this process (calharp._memory.prefault_heap)
MEASURING = frozenset({"measure", "calibrate", "validate", "compare", "report"})


def measures_here(words: Sequence[str]) -> bool:
    """Whether a command line (its words after ``calharp``) measures photos in this process:
    a command of :data:`MEASURING` without ``--scheduler`` (a Dask cluster measures) nor
    ``-j``/``--jobs`` other than 1 (worker processes do, each with its own allocator)."""
    if not words or words[0] not in MEASURING:
        return False
    rest = list(words[1:]) + [""]
    for w, after in zip(rest, rest[1:], strict=False):
        if w == "--":
            break
        if w == "--scheduler" or w.startswith("--scheduler="):
            return False
        if w in ("-j", "--jobs"):
            jobs = after
        elif w.startswith(("--jobs=", "-j")):
            jobs = w.split("=", 1)[1] if w.startswith("--") else w[2:]
        else:
            continue
        if jobs.strip() != "1":
            return False
    return True


def command_parser(name: str) -> Parser:
    """The full parser of one command (its module imported)."""
    mod = importlib.import_module(COMMANDS[name][0])
    p = Parser(prog=f"calharp {name}", description=mod.HELP,
               formatter_class=argparse.RawDescriptionHelpFormatter)
    mod.add_arguments(p)
    return p


def build_parser(command: str | None = None, *, full: bool = False) -> Parser:
    """The calharp parser with the full sub-parser of ``command`` (of every command if
    ``full``); only those commands' modules are imported, so ``calharp --help`` is instant."""
    from .. import __version__

    parser = Parser(prog="calharp", description=__doc__,
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"calharp {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for name, (modname, helptext) in COMMANDS.items():
        if full or name == command:
            mod = importlib.import_module(modname)
            p = sub.add_parser(name, help=helptext, description=mod.HELP,
                               formatter_class=argparse.RawDescriptionHelpFormatter)
            mod.add_arguments(p)
        else:
            sub.add_parser(name, help=helptext, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the calharp command line; return the exit status."""
    import os
    import signal
    import threading

    # a fresh process (the command line's start-up), not a call from Python
    fresh = "numpy" not in sys.modules
    if fresh and not any(
            v in os.environ for v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                                      "OMP_NUM_THREADS")):
        # One BLAS thread, read by OpenBLAS (or MKL) when numpy loads, unless the caller chose:
        # a measurement's matrix products are small (the noise split's ~80 x 80) and a
        # threaded BLAS's threads spin and wait on them (a fifth of the CPU and wall time of
        # measuring a 10 Mpx photo on a busy 2-core machine); the fits already take one
        # thread (calharp.fit._lsq.blas_limits)
        os.environ["OPENBLAS_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = "1"
    from .._memory import pause_collector, prefault_heap, resume_collector, reuse_freed_memory

    argv = list(sys.argv[1:] if argv is None else argv)
    command = [w for w in argv if w != "--debug"]
    if fresh and command[:1] == ["measure"]:
        # no garbage collection while the modules load (resumed by cli.options.measure_batch)
        pause_collector()
    if reuse_freed_memory() and fresh and measures_here(command):
        # the first measurement's pages taken on the other core while the modules load
        prefault_heap()
    previous = None
    if threading.current_thread() is threading.main_thread():
        # from the first instant: a SIGTERM while the modules load ends the run as later
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return _main(argv)
    except Terminated:
        print("calharp: terminated", file=sys.stderr)
        return 143
    finally:
        resume_collector()
        if previous is not None:
            # a SIGTERM deferred out of an import comes too late once the command is done:
            # it is dropped, and nothing may interrupt this clean-up
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            while _DEFERRED:
                _DEFERRED.pop().cancel()
            signal.signal(signal.SIGTERM, previous)


def entry() -> None:
    """The ``calharp`` program (its console script and ``python -m calharp``): :func:`main`,
    then the process ends as soon as what it wrote is safe (:func:`_leave`)."""
    fresh = "numpy" not in sys.modules
    status = main()
    if fresh:
        _leave(status)
    sys.exit(status)


def _leave(status: int) -> None:
    """End the process now, with Python's exit steps that keep anything safe and without its
    finalisation.

    Done here, in the order the interpreter does them when it exits: the threads joined (the
    worker threads of every executor stopped and waited for, any other thread that is not a
    daemon waited for), the ``atexit`` functions (multiprocessing's clean-up of its
    processes, the removal of temporary folders, logging's flush) and the standard streams
    flushed. What is skipped is the interpreter's finalisation: every module's objects freed
    one by one and the garbage collector's last passes (20-30 ms of a fresh ``calharp
    measure`` on a 2 Mpx photo, more with matplotlib loaded), which write nothing. Returns
    (leaving the exit to Python) where those steps are not available or a stream cannot be
    flushed.
    """
    import atexit
    import os
    import threading

    join = getattr(threading, "_shutdown", None)
    run_exit = getattr(atexit, "_run_exitfuncs", None)
    if join is None or run_exit is None or threading.current_thread() is not \
            threading.main_thread():
        return
    join()
    run_exit()
    try:
        for stream in (sys.stdout, sys.stderr):
            if stream is not None:
                stream.flush()
    except (OSError, ValueError):
        return  # Python's own exit says what it says about it
    os._exit(status)


#: SIGTERMs re-sent shortly after arriving inside an import (see :func:`_on_sigterm`)
_DEFERRED: list[Any] = []


def _main(argv: list[str]) -> int:
    debug = "--debug" in argv
    if debug:
        argv.remove("--debug")
    name = argv[0] if argv and argv[0] in COMMANDS else None
    try:
        parser = build_parser(name)
        a = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version
        return EXIT_USAGE if exc.code not in (0, None) else EXIT_OK
    except UsageError as exc:
        print(f"calharp{' ' + name if name else ''}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if a.command is None:
        parser.print_help()
        return EXIT_USAGE
    a.argv = argv[1:]  # the command's own words, for the provenance of what it writes
    mod = importlib.import_module(COMMANDS[a.command][0])
    # a fresh context: the inputs a command protects from its writer do not leak to the next
    return contextvars.copy_context().run(
        run_guarded, lambda: mod.run(a), a.command, debug)


class Terminated(BaseException):
    """SIGTERM arrived: unwinds like Ctrl-C, so that temporary files are removed."""


def _on_sigterm(signum: int, frame: Any) -> None:
    import os
    import signal
    import threading

    f = frame
    while f is not None:
        if f.f_code.co_filename.startswith("<frozen importlib"):
            # inside an import: an exception raised here becomes an ImportError (numpy's C
            # imports turn it into one), which code may catch and go on; ask again shortly
            t = threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGTERM))
            t.daemon = True
            _DEFERRED.append(t)
            t.start()
            return
        f = f.f_back
    # once: a second SIGTERM during the clean-up must not interrupt it (half-removed
    # temporary files, a traceback from a finalizer)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated()


def run_guarded(fn: Callable[[], int], name: str, debug: bool) -> int:
    """Run a command: one line on stderr for every error, and its exit status.

    SIGTERM is turned into an exception while the command runs (in the main thread), so the
    output writer's clean-up runs; a closed standard output (``calharp measure | head``) ends
    the command quietly; an ``OSError`` (disk full...) is one line.
    """
    import signal
    import threading
    import warnings

    from ..io import InputError

    previous = None
    if threading.current_thread() is threading.main_thread() \
            and signal.getsignal(signal.SIGTERM) is not signal.SIG_IGN:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    said: set[str] = set()

    def plain(message, category, filename, lineno, file=None, line=None) -> None:
        # library warnings: one plain line each, once, never Python's source-line format
        text = " ".join(str(message).split())
        if text not in said:
            said.add(text)
            print(f"calharp {name}: warning: {text}", file=sys.stderr)

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            # a file Python's import left open when a signal interrupted it is not the user's
            warnings.simplefilter("ignore", ResourceWarning)
            warnings.showwarning = plain
            return fn()
    except SystemExit as exc:
        return EXIT_USAGE if exc.code not in (0, None) else EXIT_OK
    except UsageError as exc:
        print(f"calharp {name}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_PIPE
    except (InputError, IsADirectoryError) as exc:
        if debug:
            raise
        print(f"calharp {name}: {words(exc)}", file=sys.stderr)
        return EXIT_FAILED
    except OSError as exc:  # disk full, permissions... (the writer's own are InputErrors)
        if debug:
            raise
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"calharp {name}: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_FAILED
    except MemoryError:
        if debug:
            raise
        print(f"calharp {name}: out of memory; use smaller photos (--max-pixels) or fewer "
              "--jobs", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"calharp {name}: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print(f"calharp {name}: terminated", file=sys.stderr)
        return 143
    except Exception as exc:
        if debug:
            raise
        if _out_of_memory(exc):
            print(f"calharp {name}: out of memory ({type(exc).__name__}); use smaller photos "
                  "(--max-pixels) or fewer --jobs", file=sys.stderr)
            return EXIT_FAILED
        print(f"calharp {name}: internal error: {type(exc).__name__}: {exc} "
              "(run with --debug for the traceback, and please report it)", file=sys.stderr)
        return EXIT_FAILED
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _out_of_memory(exc: BaseException) -> bool:
    """Whether an exception is a C++ allocation failure (OpenCV's ``std::bad_alloc``)."""
    text = str(exc)
    return "bad_alloc" in text or "Insufficient memory" in text or "Failed to allocate" in text


def _silence_stdout() -> None:
    """After a broken pipe, point stdout at /dev/null so that Python's exit flush is quiet."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass
