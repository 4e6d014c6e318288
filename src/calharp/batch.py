"""The one runner of photos: :func:`measure` measures a batch on any executor (this process,
worker processes, a Dask cluster), with the journal and ``resume``, the error policy (a bad
photo is recorded, never ends the batch), progress, and an optional per-photo hook that gets
each decoded photo with its result (plots, the report: nothing decodes a photo twice).

Coordinates: (0, 0) is the centre of the top-left pixel, x to the right, y down.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor
from dataclasses import replace
from typing import Any

import numpy as np

from .errors import Name, Text
from .io import ImageData, InputError, as_image_data
from .journal import Journal, model_identity, photo_key, read_journal
from .lines import LineParams
from .pipeline import MeasureParams, measure_image
from .results import ImageResult, MeasureResult

__all__ = ["measure", "measure_one"]


def _error_result(item: Any, message: str) -> ImageResult:
    path = str(item) if isinstance(item, (str, os.PathLike)) else getattr(item, "path", None)
    return ImageResult(path=path, width=None, height=None, lines=[], error=message)


#: a per-photo hook: called with the decoded photo and its result where the photo was measured
#: (a worker process, a Dask worker: a module-level function, picklable), its value kept
Keep = Callable[[ImageData, ImageResult], Any]


def measure_one(item: Any, params: MeasureParams, model: Any = None,
                scale_model: bool = False, keep: Keep | None = None) -> Any:
    """Measure one photo of a batch, never raising for a bad photo.

    The task every executor runs (:mod:`calharp.parallel`): the photo is read, the model
    fitted to its frame and checked (:func:`calharp.models.base.model_for_frame`), the photo
    measured. Any failure is the photo's ``error``: an :class:`InputError` with its message,
    anything else as ``internal error: ...``, so one bad file never ends a batch.

    Returns
    -------
    ImageResult, or (ImageResult, kept) with `keep`
        ``kept`` is ``keep(photo, result)`` (None for a photo that failed): what the caller
        keeps of the decoded photo (a reduced picture), so that it is never decoded again.
    """
    kept = None
    try:
        img = as_image_data(item, channel=params.channel, max_pixels=params.max_pixels)
        m = None
        if model is not None:  # (the models' modules only when there is one)
            from .models.base import model_for_frame

            m = model_for_frame(model, img.width, img.height, scale=scale_model,
                                name=img.path or "<array>")
        r = measure_image(img, params, model=m)
        if keep is not None:
            kept = keep(img, r)
    except InputError as exc:
        r = _error_result(item, exc.text)
    except MemoryError:
        r = _error_result(item, Text(f"{_name(item)}: out of memory; lower ",
                                     Name("max_pixels"), " or use a smaller photo"))
    except Exception as exc:
        text = str(exc)
        if "bad_alloc" in text or "Insufficient memory" in text or "Failed to allocate" in text:
            r = _error_result(item, Text(
                f"{_name(item)}: out of memory ({type(exc).__name__}); lower ",
                Name("max_pixels"), ", use fewer ", Name("jobs"), " or a smaller photo"))
        else:
            r = _error_result(item, f"{_name(item)}: internal error: {type(exc).__name__}: "
                              f"{exc} (please report it)")
    return r if keep is None else (r, kept)


def measure(
    images: np.ndarray | str | os.PathLike | ImageData | Sequence[Any] | Iterable[Any],
    params: MeasureParams | None = None,
    *,
    model: Any = None,
    scale_model: bool = False,
    on_error: str = "record",
    progress: Callable[[ImageResult], None] | None = None,
    executor: Executor | None = None,
    journal: str | os.PathLike | None = None,
    resume: bool = False,
    journal_raw: bool = True,
    keep: Keep | None = None,
    **overrides: Any,
) -> MeasureResult:
    """Measure the straightness of the string edges in one or several harp photos.

    Parameters
    ----------
    images : path, array, ImageData, or a sequence of them
        The photos.
    params : MeasureParams, optional
        Parameters; keyword ``overrides`` (``t=60``, ``sigma=1.5``...) replace single fields.
    model : object with ``undistort(xy)`` or a callable, optional
        A distortion correction applied to the edge points before smoothing. A model is fitted
        to each photo's frame and checked to be a correction of it
        (:func:`calharp.models.check_correction`); a degenerate one fails every photo.
    scale_model : bool
        Rescale a third-party calibration made for another image size of the same aspect ratio.
    on_error : {'record', 'raise'}
        Whether a bad photo is recorded (``error`` set, the others measured) or raises
        :class:`InputError` once the batch is done.
    progress : callable, optional
        Called with each :class:`ImageResult` as it is done (in the order they finish).
    executor : concurrent.futures.Executor, optional
        Where the photos are measured (:func:`calharp.parallel.executor`: processes, a Dask
        cluster); in this process by default. The results do not depend on it.
    journal : path, optional
        A JSON-lines file (schema ``calharp.journal/1``) to which each photo's result is
        appended as soon as it is done, so an interrupted batch keeps what it measured.
    resume : bool
        With ``journal``: photos the journal records (same path, size and modification time,
        same parameters, same model) are not measured again; their recorded results are used.
    journal_raw : bool
        Whether the journal records each line's raw edge points (needed to write them or to
        draw the lines of resumed photos; without them a journal is about the size of the
        JSON).
    keep : callable, optional
        ``keep(photo, result)``, called where each photo was measured with the decoded photo
        (:class:`~calharp.io.ImageData`) and its result; what it returns is in the result's
        ``kept`` (None for a photo that failed or was taken from the journal). A picture of
        the photo for a plot or the report is made this way, without decoding it again; on
        worker processes or Dask it must be picklable (a module-level function).

    Returns
    -------
    MeasureResult
        The photos in the order given.

    Examples
    --------
    >>> from calharp.synth import HarpScene, Look, Strings, render
    >>> harp = render(HarpScene(640, 480, Strings(n_strings=4), look=Look(noise=0.5, seed=1)))
    >>> res = measure(harp.image)
    >>> res.summary.n_lines
    8
    """
    from concurrent.futures import as_completed

    from .parallel import SerialExecutor

    if params is not None and not isinstance(params, MeasureParams):
        raise TypeError(f"params should be a MeasureParams (keyword overrides such as t=10 "
                        f"replace single fields), got {type(params).__name__}")
    if executor is not None and not callable(getattr(executor, "submit", None)):
        raise TypeError(f"executor should be a concurrent.futures.Executor (see "
                        f"calharp.parallel.executor), got {type(executor).__name__}")
    if isinstance(model, (str, bytes, os.PathLike)):
        raise TypeError(f"model should be a loaded model, not the path {model!r}: give "
                        "calharp.load_model(path)")
    p = params or MeasureParams()
    if overrides:
        line_fields = {f for f in LineParams.__dataclass_fields__}
        lp = {k: v for k, v in overrides.items() if k in line_fields}
        mp = {k: v for k, v in overrides.items() if k not in line_fields}
        p = replace(p, **mp)
        if lp:
            p = replace(p, lines=replace(p.lines, **lp))
    if on_error not in ("record", "raise"):
        raise ValueError(f"on_error should be 'record' or 'raise', got {on_error!r}")
    if resume and journal is None:
        raise ValueError("resume needs a journal")
    items = _batch_items(images)
    if model is not None and getattr(model, "image_size", None) is not None \
            and not scale_model:
        from .models.base import check_correction

        check_correction(model, *model.image_size)  # a degenerate model: one ValueError
    pdict = p.to_dict()
    ident = model_identity(model, scale_model)
    done = read_journal(journal, pdict, model=ident) if resume and journal is not None else {}
    keys = [photo_key(it) for it in items]
    results: list[ImageResult | None] = [None] * len(items)
    kept: list[Any] = [None] * len(items)
    log = (Journal(journal, pdict, fresh=not resume, model=ident, raw=journal_raw)
           if journal is not None else None)
    ex = executor or SerialExecutor()

    def finish(fut: Any, i: int) -> None:
        try:
            r = fut.result()
            if keep is not None:
                r, kept[i] = r
        except Exception as exc:  # the worker itself died (killed, out of memory)
            r = _error_result(items[i], f"{_name(items[i])}: the worker measuring it failed "
                              f"({type(exc).__name__}: {exc})")
        if isinstance(items[i], (str, os.PathLike)) and r.path != str(items[i]):
            r = replace(r, path=str(items[i]))  # sent absolute; reported as given
        results[i] = r
        key = keys[i]
        if log is not None and key is not None and r.error is None:
            log.add(key, r)
        if progress is not None:
            progress(r)

    try:
        pending = {}
        for i, (item, key) in enumerate(zip(items, keys, strict=True)):
            if key is not None and key in done:
                results[i] = done[key]
                if progress is not None:
                    progress(done[key])
                continue
            # absolute: a worker elsewhere (Dask) resolves a relative path in its own folder
            sent = os.path.abspath(item) if isinstance(item, (str, os.PathLike)) else item
            fut = (ex.submit(measure_one, sent, p, model, scale_model) if keep is None
                   else ex.submit(measure_one, sent, p, model, scale_model, keep))
            if fut.done():  # this process (SerialExecutor): journal it before the next photo
                finish(fut, i)
            else:
                pending[fut] = i
        for fut in as_completed(pending):
            finish(fut, pending[fut])
    finally:
        if log is not None:
            log.close()
    out = [r for r in results if r is not None]
    if on_error == "raise":
        bad = [r.error for r in out if r.error is not None]
        if bad:
            raise InputError(bad[0])
    return MeasureResult(images=out, parameters=pdict,
                         kept=[k for k, r in zip(kept, results, strict=True) if r is not None]
                         if keep is not None else None)


def _batch_items(images: Any) -> list[Any]:
    """The photos of a batch: one path, array or ImageData, or a sequence of them; anything
    else (bytes, an open file, a 1-D or object array, a number) is refused."""
    one = (str, os.PathLike, ImageData)

    def check(x: Any, where: str) -> Any:
        if isinstance(x, str):
            if not x:
                raise InputError(f"{where}: an empty path; give a photo file or folder")
            return x
        if isinstance(x, one):
            return x
        if isinstance(x, np.ndarray):
            if x.ndim not in (2, 3) or x.dtype == object or x.dtype.kind not in "buif":
                raise TypeError(f"{where}: an image array should be 2-D (gray) or 3-D (RGB) "
                                f"of numbers, got shape {x.shape} dtype {x.dtype}")
            return x
        raise TypeError(f"{where}: a photo should be a path, an image array or an ImageData, "
                        f"got {type(x).__name__}")

    if isinstance(images, (*one, np.ndarray)):
        return [check(images, "images")]
    if isinstance(images, (bytes, bytearray, memoryview)) or hasattr(images, "read") \
            or not isinstance(images, Iterable):
        raise TypeError(f"images should be a path, an image array, an ImageData or a sequence "
                        f"of them, got {type(images).__name__}")
    return [check(x, f"images[{i}]") for i, x in enumerate(images)]


def _name(item: Any) -> str:
    return str(item) if isinstance(item, (str, os.PathLike)) else "<array>"
