"""Dataclasses made without compiling their ``__repr__``, ``__eq__`` and ``__hash__``.

:func:`dataclasses.dataclass` writes each method of a class as source text and compiles it when
the class is made: with Python 3.11, about 0.15 ms a method, five or six methods a frozen class.
The measurement path defines some 25 classes, so a fresh ``calharp measure`` spends ~25 ms
compiling them, most of it on methods a measurement never calls (``__repr__``, ``__eq__``,
``__hash__``). :func:`record` is :func:`~dataclasses.dataclass` with those three methods
shared: one function each, reading the class's field names (kept when the class is made), that
returns what the compiled method returns (the same text, the same tuples compared and hashed,
``NotImplemented`` for another class, ``...`` for a recursive repr). The class is a dataclass
like any other (:func:`~dataclasses.fields`, :func:`~dataclasses.replace`,
:func:`~dataclasses.asdict`; its ``__init__`` and a frozen class's ``__setattr__`` are
dataclass's own).
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from typing import Any, TypeVar, dataclass_transform

__all__ = ["record"]

T = TypeVar("T")


@dataclass_transform(field_specifiers=(dataclasses.field, dataclasses.Field))
def record(*, frozen: bool = False, eq: bool = True) -> Callable[[type[T]], type[T]]:
    """``dataclasses.dataclass(frozen=frozen, eq=eq)`` with a shared ``__repr__`` (and
    ``__eq__``, ``__hash__`` as dataclass would add them).

    Examples
    --------
    >>> @record(frozen=True)
    ... class Point:
    ...     x: float
    ...     y: float = 0.0
    >>> p = Point(1.0)
    >>> p, p == Point(1.0, 0.0), hash(p) == hash((1.0, 0.0)), p == (1.0, 0.0)
    (Point(x=1.0, y=0.0), True, True, False)
    """

    def wrap(cls: type[T]) -> type[T]:
        own = cls.__dict__
        explicit_hash = "__hash__" in own and not (own["__hash__"] is None and "__eq__" in own)
        made = dataclasses.dataclass(frozen=frozen, repr=False, eq=False)(cls)
        fields = dataclasses.fields(made)  # type: ignore[arg-type]
        if "__repr__" not in own:
            _add(made, "__repr__", _repr_fn(tuple(f.name for f in fields if f.repr)))
        if eq:
            compared = tuple(f.name for f in fields if f.compare)
            if "__eq__" not in own:
                _add(made, "__eq__", _eq_fn(compared))
            # dataclass's rule (unsafe_hash=False): a frozen class hashes its compared fields
            # (those with hash=None or True), another loses the hash of object
            if not explicit_hash:
                if frozen:
                    hashed = tuple(f.name for f in fields
                                   if (f.compare if f.hash is None else f.hash))
                    _add(made, "__hash__", _hash_fn(hashed))
                else:
                    made.__hash__ = None  # type: ignore[assignment]
        return made

    return wrap


def _add(cls: type, name: str, fn: Callable[..., Any]) -> None:
    fn.__name__ = name
    fn.__qualname__ = f"{cls.__qualname__}.{name}"
    setattr(cls, name, fn)


def _values(names: tuple[str, ...]) -> Callable[[Any], tuple]:
    """The tuple of an object's attributes ``names`` (what ``(self.a, self.b,)`` makes)."""
    return lambda obj: tuple([getattr(obj, n) for n in names])


def _repr_fn(names: tuple[str, ...]) -> Callable[[Any], str]:
    running: set[tuple[int, int]] = set()

    def __repr__(self: Any) -> str:
        key = id(self), threading.get_ident()
        if key in running:
            return "..."
        running.add(key)
        try:
            return self.__class__.__qualname__ + "(" + ", ".join(
                [f"{n}={getattr(self, n)!r}" for n in names]) + ")"
        finally:
            running.discard(key)

    return __repr__


def _eq_fn(names: tuple[str, ...]) -> Callable[[Any, Any], Any]:
    values = _values(names)

    def __eq__(self: Any, other: Any) -> Any:
        if other.__class__ is self.__class__:
            return values(self) == values(other)
        return NotImplemented

    return __eq__


def _hash_fn(names: tuple[str, ...]) -> Callable[[Any], int]:
    values = _values(names)

    def __hash__(self: Any) -> int:
        return hash(values(self))

    return __hash__
