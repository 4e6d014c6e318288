"""The journal of a batch: one JSON line per photo measured (schema ``calharp.journal/1``),
appended as each is done, so that an interrupted batch keeps its work and ``resume`` continues
it with the same parameters and the same model (:func:`calharp.batch.measure`).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, Name, ParameterError, Text
from .pipeline import _corrector
from .results import ImageResult

__all__ = ["photo_key", "model_identity", "read_journal", "JournalMismatchError", "Journal"]


def photo_key(item: Any) -> str | None:
    """The journal key of a photo on disk: its absolute path, size and modification time (a
    photo replaced since is measured again); None for arrays."""
    if not isinstance(item, (str, os.PathLike)):
        return None
    try:
        st = os.stat(item)
    except OSError:
        return None
    return f"{os.path.abspath(item)}|{st.st_size}|{st.st_mtime_ns}"


def model_identity(model: Any, scale_model: bool = False) -> str | None:
    """A fingerprint of a correction, recorded in a journal's header so that ``resume``
    never mixes photos corrected by two models (or corrected and uncorrected ones).

    The model's corrections of a 9 x 9 grid over its frame (1000 x 1000 px when it records
    no size), rounded to 1e-9 px, hashed with its type: any change of a coefficient, centre
    or size changes it. None without a model.
    """
    if model is None:
        return None
    import hashlib

    size = getattr(model, "image_size", None) or (1000, 1000)
    try:
        correct = _corrector(model)
        assert correct is not None  # a model was given
        w, h = float(size[0]), float(size[1])
        gx, gy = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 9))
        q = np.asarray(correct(np.column_stack([gx.ravel(), gy.ravel()])),
                       dtype=np.float64)
        digest = hashlib.sha256(np.round(q, 9).tobytes()).hexdigest()[:32]
    except Exception:  # noqa: BLE001 - a model that cannot correct is refused elsewhere
        digest = "unevaluable"
    return f"{type(model).__name__}:{list(size)}:{int(bool(scale_model))}:{digest}"


def read_journal(path: str | os.PathLike, parameters: dict[str, Any], *,
                 model: str | None = None) -> dict[str, ImageResult]:
    """The photos a journal records as done (key -> result), for ``resume``.

    The journal must begin with its header (schema ``calharp.journal/1``, the measurement
    parameters and the model's :func:`model_identity`), and both must be those of the resumed
    run: a journal with no header, of an unknown schema, or made with other parameters or
    another model (or none) is refused (:class:`JournalMismatchError`), since its figures would
    not be comparable. A record line that does not parse (the last one of a run killed while
    writing it) is skipped.
    """
    import json

    from .io import check_regular_file
    from .results import SCHEMA_JOURNAL

    done: dict[str, ImageResult] = {}
    try:
        check_regular_file(path, "journal (JSON lines)")
        with open(path, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        return done
    except OSError as exc:
        raise InputError(f"{path}: cannot read the journal ({exc.strerror or exc})") from None
    lines = data.decode("utf-8", "replace").splitlines()
    if not any(line.strip() for line in lines):
        return done
    want = json.loads(json.dumps(parameters, default=str))
    refuse = Text("remove it, or measure without ", Name("resume", "resume=True"))
    try:
        head = json.loads(lines[0])
    except ValueError:
        head = None
    if not isinstance(head, dict) or "parameters" not in head:
        raise JournalMismatchError(f"{path}: not a calharp journal (its first line is not a "
                                   f"header of schema {SCHEMA_JOURNAL}); ", refuse)
    if head.get("schema") != SCHEMA_JOURNAL:
        raise JournalMismatchError(f"{path}: a journal of schema {str(head.get('schema'))[:40]!r}"
                                   f", this calharp reads {SCHEMA_JOURNAL}; ", refuse)
    if head["parameters"] != want:
        diff = sorted(k for k in set(want) | set(head["parameters"] if isinstance(
            head["parameters"], dict) else {}) if not isinstance(head["parameters"], dict)
            or head["parameters"].get(k) != want.get(k))
        raise JournalMismatchError(
            f"{path}: this journal was made with other measurement parameters "
            f"({', '.join(diff[:4]) or 'all'}); ", refuse)
    if head.get("model") != model:
        was, now = ("no model" if v is None else "a model" for v in (head.get("model"), model))
        what = "another model" if head.get("model") and model else f"{was}, this run {now}"
        raise JournalMismatchError(f"{path}: this journal was measured with {what}; resume "
                                   "with the same ", Name("model"), ", or ", refuse)
    for line in lines[1:]:
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if not isinstance(rec, dict) or rec.get("schema") != SCHEMA_JOURNAL \
                or "parameters" in rec:
            raise JournalMismatchError(f"{path}: a line of this journal is not a record of "
                                       f"schema {SCHEMA_JOURNAL}; ", refuse)
        try:
            done[str(rec["key"])] = ImageResult.from_dict(rec["result"])  # the last record wins
        except (KeyError, TypeError, AttributeError, ValueError):
            continue
    return done


class JournalMismatchError(InputError):
    """A journal that the resumed run cannot continue: no header, another schema, other
    measurement parameters or another model."""


class Journal:
    """Append-only JSON lines, one per finished photo, flushed and synced as they come."""

    def __init__(self, path: str | os.PathLike, parameters: dict[str, Any], fresh: bool, *,
                 model: str | None = None, raw: bool = True):
        import json

        from .results import SCHEMA_JOURNAL

        self._json = json
        self.schema = SCHEMA_JOURNAL
        self.path, self.raw = str(path), raw
        p = Path(path)
        try:
            st = os.stat(p)
        except FileNotFoundError:
            st = None
        except OSError as exc:
            raise self._error(exc) from None
        if st is not None and not stat.S_ISREG(st.st_mode):
            raise ParameterError(f"{p}: the journal is not a regular file (a device, FIFO or "
                                 "folder); give ", Name("journal"), " FILE")
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            self.fh = open(p, "w" if fresh or st is None else "a", encoding="utf-8")
        except OSError as exc:
            raise self._error(exc) from None
        if self.fh.tell() == 0:
            self._write({"schema": SCHEMA_JOURNAL, "parameters": parameters, "model": model})

    def _error(self, exc: OSError) -> InputError:
        from .io import _os_error

        return _os_error(f"{self.path} (the journal)", exc)

    def _write(self, rec: dict[str, Any]) -> None:
        import errno

        try:
            self.fh.write(self._json.dumps(rec, default=str) + "\n")
            self.fh.flush()
            try:
                os.fsync(self.fh.fileno())
            except OSError as exc:  # fsync unsupported here is fine; a failed write-back not
                if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EIO):
                    raise
        except OSError as exc:
            raise self._error(exc) from None

    def add(self, key: str, result: ImageResult) -> None:
        rec = result.to_dict(full=True)
        if not self.raw:  # what the outputs need, not the raw points (the journal's bulk)
            for ln in (*rec["lines"], *rec["centres"]):
                ln["raw_points"] = []
        self._write({"schema": self.schema, "key": key, "result": rec})

    def close(self) -> None:
        self.fh.close()
