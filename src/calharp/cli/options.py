"""What the commands share: exit codes, the one-line usage parser, the measurement options,
model loading and the output checks.

Nothing here imports numpy or OpenCV at module level, so that ``calharp --help`` stays instant.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn

from ..numbers import fixed

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
EXIT_PIPE = 141  # 128 + SIGPIPE: standard output closed by the reader (measure | head)


class UsageError(Exception):
    """A usage error: printed as one line, exit status 2."""


def flag(parameter: str) -> str:
    """The command line's flag for a parameter of the library (``max_pixels``: ``--max-pixels``):
    every flag is its parameter's name with dashes."""
    return "--" + parameter.replace("_", "-")


def words(message: object) -> str:
    """A library message or error (:class:`calharp.errors.Text`) in the command line's words:
    the parameters it names spelled as flags."""
    from ..errors import spelled

    return spelled(message, flag)


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and raise :class:`UsageError`."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(message)

    def _get_values(self, action: argparse.Action, arg_strings: list[str]) -> Any:
        # argparse drops a "--" value (--jobs=--) and hands the option an empty list
        if action.option_strings and action.nargs is None and arg_strings == ["--"]:
            self.error(f"argument {'/'.join(action.option_strings)}: expected a value, got "
                       "'--'")
        return super()._get_values(action, arg_strings)


def split_text(s: Any) -> str:
    """A Summary's noise-separated figures in words: the shape the lines keep once the
    photo's noise is taken out, and that noise; or why they are not available."""
    if s.shape_rms_px is None:
        return f"noise separated: {s.split_note}"
    return (f"noise separated: shape {fmt(s.shape_rms_px)} +- {fmt(s.shape_rms_err_px)} px, "
            f"edge noise {fmt(s.noise_px)} px ({s.n_strings_split} "
            f"string{'s' if s.n_strings_split != 1 else ''})")


def positive_float(s: str) -> float:
    v = float(s)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"should be > 0, got {s}")
    return v


def bounded(lo: float, hi: float, *, integer: bool = False, open_low: bool = False):
    """An argparse type: a finite number in ``[lo, hi]`` (``(lo, hi]`` with ``open_low``),
    whole with ``integer``; anything else is a one-line usage error naming the range."""
    import math

    def parse(s: str) -> float | int:
        what = "a whole number" if integer else "a number"
        span = f"{'>' if open_low else '>='} {lo:g} and <= {hi:g}"
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"should be {what} {span}, got {s!r}") from None
        if integer and (not math.isfinite(v) or v != int(v)):
            raise argparse.ArgumentTypeError(f"should be {what} {span}, got {s!r}")
        if not (math.isfinite(v) and (v > lo if open_low else v >= lo) and v <= hi):
            raise argparse.ArgumentTypeError(f"should be {span}, got {s}")
        return int(v) if integer else v

    parse.__name__ = "number"  # argparse names the type in "invalid number value"
    return parse


def param_range(name: str, *, integer: bool = False):
    """The argparse type of a measurement parameter: :func:`bounded` by its range in
    :data:`calharp.ranges.PARAM_RANGES`, the one :class:`calharp.pipeline.MeasureParams`
    checks."""
    from ..ranges import OPEN_LOW, PARAM_RANGES

    lo, hi = PARAM_RANGES[name]
    return bounded(lo, hi, integer=integer, open_low=name in OPEN_LOW)


fmt = fixed  # a figure with nd decimals, "-" when missing (calharp.numbers)


def add_measurement_options(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """The options that set :class:`calharp.pipeline.MeasureParams` (shared by the commands)."""
    p.add_argument("-t", "--subsample", type=param_range("t"), default=30.0, metavar="T",
                   help="smoothing/sub-sampling factor t, Gaussian sigma 0.8 sqrt(t^2-1), "
                        "1..1000 (default: 30; 1 = no smoothing)")
    p.add_argument("-m", "--oversample", type=param_range("m", integer=True), default=1,
                   metavar="M", help="re-sampling step = mean point spacing / M, 1..20 "
                                     "(default: 1)")
    p.add_argument("--sigma", type=param_range("sigma"), default=None,
                   help="Gaussian pre-filter of the edge detector, px, above 0 up to 10 "
                        "(default: automatic, "
                        "1.0, or the photo's edge blur when it exceeds 1.5 px)")
    p.add_argument("--variant", choices=("ipol", "seed"), default="ipol",
                   help="Devernay sub-pixel variant (default: ipol, the more accurate; "
                        "docs/devernay.md)")
    p.add_argument("--vertex", choices=("gaussian", "parabola"), default="gaussian",
                   help="sub-pixel offset from the three gradient norms: parabola through their "
                        "logarithms (gaussian, default: no pixel-locking bias) or through the "
                        "norms (parabola, Devernay's)")
    p.add_argument("--low", type=param_range("low"), help="threshold on the gradient norm of "
                   "edge points, units 0..255 per px, 0..1000 (default: automatic from the "
                   "noise)")
    p.add_argument("--high", type=param_range("high"), help="least median gradient norm of a "
                   "traced edge, 0..1000 (default: none; LSD validates the strings)")
    p.add_argument("--min-length", type=bounded(0, 1e6, open_low=True), default=200.0,
                   metavar="PX", help="shortest line kept, px of edge chain, above 0 up to "
                                      "1e6 (default: 200; on photos smaller than 600 px a "
                                      "third of the smaller side)")
    p.add_argument("--max-gap", type=bounded(0, 1e6), default=250.0, metavar="PX",
                   help="longest stretch without edge points bridged inside one line, 0..1e6 "
                        "(default: 250); a longer one ends the line")
    p.add_argument("--pairs", choices=("auto", "require", "keep"), default="auto",
                   help="lines not paired into a string: dropped once 2 strings are found "
                        "(auto, default), always dropped (require), or kept (keep)")
    p.add_argument("--keep-steps", action="store_true",
                   help="measure unpaired edges whose two far sides differ (a frame, a "
                        "shadow, the sheet's border) as lines (default: refused, named in the "
                        "photo's warnings and listed in the JSON's 'refused')")
    p.add_argument("--max-string-width", type=bounded(0, 1e4, open_low=True), default=None,
                   metavar="PX", help="widest string paired, px, above 0 up to 1e4 (default: "
                                      "3%% of the photo's diagonal, at least 20)")
    p.add_argument("--strings", choices=("auto", "dark", "bright"), default="auto",
                   help="strings darker or brighter than the sheet (default: auto, read from "
                        "the photo: the reading with the narrower pairs)")
    p.add_argument("--lsd-scale", type=param_range("lsd_scale"),
                   help="LSD working scale, where strings are first found, above 0 up to 1 "
                        "(default: "
                        "automatic, 0.8 on the photo reduced 4 times from 1.5 Mpx)")
    p.add_argument("--channel", choices=("luminance", "r", "g", "b"),
                   help="colour channel to measure (default: luminance)")
    p.add_argument("--max-pixels", type=bounded(1, 2e9), default=120e6, metavar="N",
                   help="refuse photos above N pixels, 1..2e9 (default: 120e6, about 7 GB of "
                        "memory)")


jobs_arg = bounded(0, 1024, integer=True)


def add_batch_options(p: argparse.ArgumentParser | argparse._ArgumentGroup,
                      quiet_help: str = "no table on stdout and no progress on stderr "
                                        "(errors still shown)") -> None:
    """Where and how loudly a batch of photos is measured: --jobs, --scheduler, -q."""
    p.add_argument("-j", "--jobs", type=jobs_arg, default=None, metavar="N",
                   help="measure N photos at a time in worker processes, 0..1024 (0 = one per "
                        "CPU, 1 = in this process; default: one per CPU for a batch of 8 Mpx "
                        "or more in all when the CPUs are free, else 1); the results do not "
                        "depend on N")
    p.add_argument("--scheduler", metavar="ADDRESS", type=scheduler_arg,
                   help="measure on a Dask cluster (tcp://HOST:PORT; needs calharp[dask]) "
                        "instead of this machine (default: none); the photos' absolute paths "
                        "are sent, so the workers must see the same files there")
    p.add_argument("-q", "--quiet", action="store_true", help=quiet_help)


def add_journal_options(p: argparse.ArgumentParser | argparse._ArgumentGroup,
                        beside: str = "--json", what: str = "JSON") -> None:
    """--journal and --resume: each photo's result appended to a journal as it is done, and an
    interrupted batch continued (every command that measures photos)."""
    p.add_argument("--journal", metavar="FILE",
                   help="append each photo's result to this JSON-lines file as soon as it is "
                        f"done (default: {what}.journal.jsonl next to {beside}, removed once "
                        f"the {what} is written; kept when given)")
    p.add_argument("--resume", action="store_true",
                   help="skip the photos the journal already holds (same file, same "
                        "parameters): continue an interrupted batch")


def journal_path(a: argparse.Namespace, outputs: Sequence[str | None], beside: str = "--json"
                 ) -> tuple[str | None, bool]:
    """The journal of a run (--journal, else beside its first file output), and whether it is
    kept once the outputs are written; --resume without one is a usage error."""
    import stat

    journal, keep = None, False
    if getattr(a, "journal", None):
        journal, keep = a.journal, True
    for out in outputs if journal is None else ():
        if not out or out == "-":
            continue
        try:
            regular = stat.S_ISREG(os.stat(out).st_mode)
        except OSError:
            regular = True  # not there yet (or unreadable: the writer says why)
        if regular:  # a device or FIFO output (/dev/null) gets no journal beside it
            journal = f"{out}.journal.jsonl"
            break
    if getattr(a, "resume", False) and journal is None:
        raise UsageError(f"--resume needs a journal: give --journal FILE (or the {beside} "
                         "of the interrupted run)")
    return journal, keep


@contextlib.contextmanager
def journal_kept(journal: str | None, keep: bool) -> Iterator[None]:
    """Around a command's work: its default journal (``keep`` False) is removed once the
    command is done, its outputs written or its result refused (any error but a failed
    write); it stays when the command is interrupted (Ctrl-C, SIGTERM) or an output could not
    be written, for ``--resume``."""
    from ..io import OutputError

    try:
        yield
    except Exception as exc:
        if journal and not keep and not isinstance(exc, (OutputError, OSError)):
            Path(journal).unlink(missing_ok=True)
        raise
    else:
        if journal and not keep:
            Path(journal).unlink(missing_ok=True)


def scheduler_arg(s: str) -> str:
    """A Dask scheduler's address: ``tcp://HOST:PORT`` (``HOST:PORT`` means tcp)."""
    import re

    addr = s if "://" in s else f"tcp://{s}"
    m = re.fullmatch(r"tcp://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(\d{1,5})", addr)
    if m is None or not 1 <= int(m.group(2)) <= 65535:
        raise argparse.ArgumentTypeError(
            f"should be a Dask scheduler's address tcp://HOST:PORT, got {s!r} (other protocols "
            "- tls, ucx, inproc - are not supported here)")
    return addr


class Progress:
    """Progress of a batch on stderr: a tqdm bar on a terminal, plain lines otherwise, and
    nothing during the first 2 s (short runs stay quiet) or with ``quiet``."""

    DELAY_S = 2.0

    def __init__(self, total: int, name: str, quiet: bool = False) -> None:
        import time

        self.total, self.name, self.quiet = total, name, quiet
        self.n, self.t0, self.bar = 0, time.monotonic(), None
        self.tty = bool(getattr(sys.stderr, "isatty", lambda: False)())
        if not quiet and self.tty and total > 1:
            try:
                from tqdm import tqdm
            except ImportError:  # plain lines then
                return
            self.bar = tqdm(total=total, unit="photo", file=sys.stderr, delay=self.DELAY_S,
                            dynamic_ncols=True, leave=False)

    def __call__(self, result: Any) -> None:
        import time

        self.n += 1
        if self.quiet:
            return
        if self.bar is not None:
            self.bar.update(1)
            return
        elapsed = time.monotonic() - self.t0
        if elapsed >= self.DELAY_S and self.total > 1:
            state = "failed" if getattr(result, "error", None) else "done"
            print(f"calharp {self.name}: {self.n}/{self.total} {state} {result.path} "
                  f"({elapsed:.0f} s)", file=sys.stderr)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def in_words(result: Any) -> Any:
    """A :class:`~calharp.results.MeasureResult` whose photos' errors read in the command
    line's words (what it prints and writes)."""
    from dataclasses import replace

    from ..errors import Text

    if not any(isinstance(im.error, Text) for im in result.images):
        return result
    return replace(result, images=[replace(im, error=words(im.error))
                                   if isinstance(im.error, Text) else im
                                   for im in result.images])


def measure_batch(a: argparse.Namespace, paths: list[str], params: Any, *, name: str,
                  model: Any = None, model_path: str | None = None, scale_model: bool = False,
                  journal: str | None = None, resume: bool = False,
                  journal_raw: bool = True, keep: Any = None) -> Any:
    """Measure photos as the batch options say (--jobs, --scheduler, -q, the journal and
    --resume) through the one runner, :func:`calharp.batch.measure`; errors of single photos
    are printed as they come, once each, and recorded in the result."""
    from .._memory import resume_collector
    from ..batch import measure
    from ..io import InputError
    from ..parallel import executor

    resume_collector()  # the modules of a measurement are loaded (calharp.cli.main)

    refused: tuple[type[Exception], ...] = ()
    if model is not None:  # (the models' modules only when there is one)
        from ..models.base import DegenerateModelError

        refused = (DegenerateModelError,)

    bar = Progress(len(paths), name, getattr(a, "quiet", False))

    def on_done(r: Any) -> None:
        if r.error is not None:
            if bar.bar is not None:
                bar.bar.write(f"calharp {name}: {words(r.error)}", file=sys.stderr)
            else:
                print(f"calharp {name}: {words(r.error)}", file=sys.stderr)
        bar(r)

    try:
        with executor(getattr(a, "jobs", 1), getattr(a, "scheduler", None),
                      items=paths) as ex:
            done = measure(paths, params, model=model, scale_model=scale_model,
                           progress=on_done, executor=ex, journal=journal, resume=resume,
                           journal_raw=journal_raw, keep=keep)
        return in_words(done)
    except ImportError as exc:
        raise UsageError(words(exc)) from None
    except refused as exc:
        raise InputError(f"{model_path or 'the model'}: refused: {exc}") from None
    finally:
        bar.close()


def add_measurement_group(p: argparse.ArgumentParser) -> None:
    """The measurement options as a group of their own (commands that measure as a step)."""
    add_measurement_options(p.add_argument_group("measurement (as calharp measure)"))


def add_camera_options(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--camera-id`` and ``--scale-model``: which camera of a model file, and whether a
    calibration made for another image size of the same aspect ratio may be rescaled."""
    p.add_argument("--camera-id", type=bounded(0, 2**31 - 1, integer=True),
                   help="camera of a COLMAP cameras.txt holding several, 0..2^31-1 (default: "
                        "the only one)")
    p.add_argument("--scale-model", action="store_true",
                   help="rescale a third-party calibration made for another image size of the "
                        "same aspect ratio (photos that are plain resizes of the calibrated "
                        "frame; default: refuse)")


def params_from_args(a: argparse.Namespace):
    """:class:`calharp.pipeline.MeasureParams` from the options of
    :func:`add_measurement_options`."""
    from ..lines import LineParams
    from ..pipeline import MeasureParams

    try:
        lp = LineParams(min_length_px=a.min_length, max_gap_px=a.max_gap, pairs=a.pairs,
                        string_polarity=a.strings, refuse_steps=not a.keep_steps,
                        max_string_width_px=a.max_string_width)
        return MeasureParams(t=a.subsample, m=a.oversample, sigma=a.sigma, variant=a.variant,
                             vertex=a.vertex, low=a.low, high=a.high, lsd_scale=a.lsd_scale,
                             lines=lp, channel=None if a.channel == "luminance" else a.channel,
                             max_pixels=int(a.max_pixels))
    except (TypeError, ValueError) as exc:  # a value argparse let through (-t=--)
        raise UsageError(f"invalid measurement option: {exc}") from None


def load_model_arg(path: str, camera_id: int | None = None) -> Any:
    """A calharp model file, or a third-party calibration (OpenCV, ROS, COLMAP, mrcal,
    discorpy): :func:`calharp.models.io.load_any_model`.

    Every failure of any reader is one line (:class:`calharp.io.InputError`) naming the file.
    """
    from ..io import InputError
    from ..models.io import load_any_model

    try:
        model = load_any_model(path, camera_id=camera_id)
        if getattr(model, "image_size", 0) is None and getattr(model, "K", None) is not None:
            import warnings

            warnings.warn(f"{path}: records no image size (image_width, image_height): it "
                          "is used on photos whose centre is near its principal point, with "
                          "no other check that it was made for their size", stacklevel=2)
        return model
    except FileNotFoundError:
        raise InputError(f"{path}: no such model file") from None
    except PermissionError:
        raise InputError(f"{path}: permission denied") from None
    except InputError:
        raise
    except RecursionError:
        raise InputError(f"{path}: not a usable model file (nested too deeply)") from None
    except MemoryError:
        raise InputError(f"{path}: not a usable model file (it asks for too much memory)"
                         ) from None
    except Exception as exc:  # any reader, any malformed file: one line, never "internal"
        msg = " ".join(str(exc).split())[:200] or type(exc).__name__
        msg = msg.replace(f"model file {path}: ", "")
        raise InputError(f"{path}: not a usable model file ({msg})") from None


def path_key(p: Path) -> str:
    return os.path.normcase(os.path.realpath(p))


def check_outputs(outputs: Iterable[str | os.PathLike | None],
                  inputs: Iterable[str | os.PathLike]) -> None:
    """Check the output files of a command before any work starts.

    Refuses an output that is one of the inputs (whatever the path that names it, links
    followed), an output that is a folder, and two outputs with one path (``-``, standard
    output, at most once); then creates the outputs' folders, and tells the output writer
    (:func:`calharp.io.write_atomic`) to refuse the inputs for the rest of the command.

    Raises
    ------
    UsageError
        Naming the output and what to do.
    """
    from ..io import protect_inputs

    inputs = list(inputs)
    ins = {path_key(Path(p)) for p in inputs}
    seen: dict[str, str] = {}
    for out in outputs:
        if out is None:
            continue
        k = "-" if str(out) == "-" else path_key(Path(out))
        if k in ins:
            raise UsageError(f"the output {out} is one of the inputs; it would be overwritten: "
                             "choose another output path")
        if k in seen:
            raise UsageError(f"two outputs are both written to {out} ({seen[k]}); give them "
                             "distinct paths")
        if k != "-":
            import errno

            try:
                os.stat(out)
            except OSError as exc:
                if exc.errno == errno.ELOOP:
                    raise UsageError(f"the output {out} is a loop of symbolic links; give "
                                     "another path") from None
        if k != "-" and Path(out).is_dir():
            raise UsageError(f"the output {out} is a folder; give a file name")
        seen[k] = str(out)
    for k, out in seen.items():
        if k != "-":
            try:
                Path(os.path.realpath(out)).parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise UsageError(f"cannot create the folder of {out}: {exc.strerror}") from None
    protect_inputs(inputs)


def harp_doubts(result: Any) -> list[str]:
    """The doubts that a measured photo is a harp photo (:func:`calharp.quality.harp_doubts`),
    in words, with what to try."""
    from ..quality import harp_doubts as doubts

    out = []
    for d in doubts(result):
        f = d.figures
        if d.code == "few_strings":
            out.append(f"{d.path}: only {f['n_paired']} string(s) with both edges found among "
                       f"{f['n_lines']} lines; is this a harp photo? the figures describe "
                       f"these lines, not the lens; "
                       f"{pairing_advice(result, f['string_reach_px'])}")
        else:
            out.append(f"{d.path}: the longest line is {f['longest_px']:.0f} px, under half "
                       f"the frame's {f['side_px']} px; harp strings cross most of the frame")
    return out


def pairing_advice(result: Any, reach_px: float) -> str:
    """What to try when a photo's edges do not pair into strings (one clause); `reach_px`,
    the widest string the pairing takes by default (:func:`calharp.quality.harp_doubts`)."""
    other = "bright" if result.string_polarity != "bright" else "dark"
    wmax = reach_px
    tips = [f"--strings {other} if the strings are {other}er than the sheet",
            f"--max-string-width PX if they are wider than {wmax:.0f} px"]
    kinds = [r.kind for r in getattr(result, "refused", [])]
    if "unparallel" in kinds:
        tips.append("--pairs keep to measure each edge of the strings whose edges are not "
                    "parallel on its own")
    if "step" in kinds:
        tips.append("--keep-steps if the refused step edges are strings' edges")
    return "try " + ", or ".join(tips)


def outlier_notes(lines: Sequence[Any], what: str = "line") -> list[str]:
    """One line per outlier among a photo's lines: which, its RMS, and the limit it crossed.

    The limit is :func:`calharp.outliers.line_outlier_rule` of the lines given (those of one
    photo, of one kind), the rule calibrate drops lines by.
    """
    from ..outliers import line_outlier_rule

    bad = [ln for ln in lines if getattr(ln, "outlier", False)]
    if not bad:
        return []
    r = line_outlier_rule([ln.rms_px for ln in lines])
    limit = r.limit_px
    rule = ("the rule's floor" if r.term == "floor" else
            "twice the photo's median" if r.term == "twice_median" else
            f"the photo's median + {r.sigma:g} robust sigmas (MAD: {r.mad_sigma_px:.4f} px)")
    out = []
    for ln in bad:
        s = "" if ln.string is None else f" (string {ln.string})"
        out.append(f"outlier {what} {ln.id}{s}: RMS {ln.rms_px:.4f} px > {limit:.4f} px, "
                   f"{rule}; flagged, kept in the headline figures")
    return out


def without_outliers(summary: Any) -> str | None:
    """The figures without the flagged lines, in words (None when none is flagged)."""
    if not getattr(summary, "n_outliers", 0):
        return None
    c = summary.clean
    n = summary.n_outliers
    return (f"without the {n} outlier line{'s' if n != 1 else ''}: pooled RMS {fmt(c.rms_px)} "
            f"px, max {fmt(c.max_px)} px, mean line RMS {fmt(c.mean_line_rms_px)} px, d_max "
            f"{fmt(c.d_max_px)} px ({c.n_lines} lines)")


def warn(name: str, message: str) -> None:
    """A one-line diagnostic on stderr."""
    print(f"calharp {name}: {message}", file=sys.stderr)
