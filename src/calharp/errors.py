"""calharp's own errors, and messages that name the parameter at fault without spelling it.

The library says what is wrong in the words of its Python API (``max_pixels``); the command
line says it in its flags (``--max-pixels``). Neither rewrites the other's text: a message that
names a parameter is a :class:`Text`, whose :class:`Name` parts each reader spells in its own
words (:meth:`Text.spelled`); as a plain ``str`` it reads in the library's.

Every error here is also the built-in exception its callers have always caught
(:class:`InputError` is a ``ValueError``, :class:`MissingDependency` an ``ImportError``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["CalharpError", "DegenerateModelError", "InputError", "MissingDependency", "Name",
           "OutputClash", "OutputError", "ParameterError", "Text", "spelled"]


class Name(str):
    """A parameter's name inside a :class:`Text`, as the Python API spells it.

    Parameters
    ----------
    parameter : str
        The keyword of the library's API (``max_pixels``); the key by which a reader (the
        command line) finds its own spelling.
    python : str, optional
        The words the library's message uses for it (default `parameter`), e.g.
        ``"allow_single_orientation=True"``.
    """

    parameter: str

    def __new__(cls, parameter: str, python: str | None = None) -> Name:
        s = super().__new__(cls, python if python is not None else parameter)
        s.parameter = parameter
        return s

    def __reduce__(self) -> tuple[Any, ...]:
        return (Name, (self.parameter, str(self)))


class Text(str):
    """A message in parts, some of them :class:`Name` s: a ``str`` in the library's words.

    Examples
    --------
    >>> t = Text("lower ", Name("max_pixels"), " or use a smaller photo")
    >>> str(t)
    'lower max_pixels or use a smaller photo'
    >>> t.spelled(lambda p: "--" + p.replace("_", "-"))
    'lower --max-pixels or use a smaller photo'
    """

    parts: tuple[str, ...]

    def __new__(cls, *parts: str) -> Text:
        flat: list[str] = []
        for p in parts:  # a Text inside a Text keeps its names
            flat.extend(p.parts if isinstance(p, Text) else (p,))
        s = super().__new__(cls, "".join(flat))
        s.parts = tuple(flat)
        return s

    def __reduce__(self) -> tuple[Any, ...]:
        return (Text, self.parts)

    @property
    def names(self) -> tuple[str, ...]:
        """The parameters named, in order."""
        return tuple(p.parameter for p in self.parts if isinstance(p, Name))

    def spelled(self, spell: Callable[[str], str]) -> str:
        """The message with each parameter spelled by ``spell(parameter)``."""
        return "".join(spell(p.parameter) if isinstance(p, Name) else str(p) for p in self.parts)


def spelled(message: object, spell: Callable[[str], str]) -> str:
    """`message` (a :class:`Text`, an error carrying one, or anything) in ``spell``'s words."""
    text = getattr(message, "text", None) if isinstance(message, BaseException) else message
    if isinstance(text, Text):
        return text.spelled(spell)
    return str(message)


class CalharpError(Exception):
    """The base of calharp's own errors."""


class _Worded(CalharpError):
    """An error whose message is a :class:`Text` (``.text``), so that it names parameters."""

    text: Text

    def __init__(self, *parts: str) -> None:
        self.text = Text(*parts)
        super().__init__(self.text)

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuild, (type(self), self.text, dict(self.__dict__)))


def _rebuild(cls: type[BaseException], text: Text, state: dict[str, Any]) -> BaseException:
    exc = cls.__new__(cls)
    Exception.__init__(exc, text)
    exc.__dict__.update(state)
    return exc


class InputError(_Worded, ValueError):
    """A photo, a file or a value given by the user cannot be used; the message says why and
    what to do (one line)."""


class OutputError(InputError):
    """An output cannot be written (an input, a folder, no space left...); the message says why."""


class OutputClash(OutputError):
    """An output that would replace an input (``other`` None), or that another input's output
    is also written to (``other``, that input), found before any work.

    Parameters
    ----------
    *parts : str
        The message (:class:`Text`).
    source : str
        The input whose output it is.
    output : str
        The output path.
    other : str, optional
        The other input written to the same output.
    """

    source: str
    output: str
    other: str | None

    def __init__(self, *parts: str, source: str, output: str, other: str | None = None
                 ) -> None:
        super().__init__(*parts)
        self.source, self.output, self.other = source, output, other


class ParameterError(InputError):
    """A value given for a parameter cannot be used, or another is needed.

    Parameters
    ----------
    *parts : str
        The message, in parts (:class:`Text`); the parameter's :class:`Name` among them.
    parameter : str, optional
        The parameter at fault (default: the first one named).
    value : object, optional
        Its value, when one was given.
    """

    parameter: str | None
    value: Any

    def __init__(self, *parts: str, parameter: str | None = None, value: Any = None) -> None:
        super().__init__(*parts)
        names = self.text.names
        self.parameter = parameter if parameter is not None else (names[0] if names else None)
        self.value = value


class DegenerateModelError(CalharpError, ValueError):
    """A model whose map over the frame is not a correction (collapses, folds, shrinks...)."""


class MissingDependency(_Worded, ImportError):
    """An optional dependency that what was asked for needs is not installed."""
