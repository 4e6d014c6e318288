"""Dataclasses made with one compiled method instead of five or six.

:func:`dataclasses.dataclass` writes each method of a class as source text and compiles it when
the class is made: with Python 3.11, 0.1-0.2 ms a method in a fresh process, six methods for a
frozen class with ``eq``. The measurement path defines some 25 classes, so a fresh
``calharp measure`` spent ~25 ms compiling them, most of it on methods a measurement never
calls. :func:`record` is :func:`~dataclasses.dataclass` with only ``__init__`` compiled; the
others are shared functions, one of each kind, reading the class's field names (kept when the
class is made), that return what the compiled methods return: ``__repr__`` (the same text,
``...`` for a recursive repr), ``__eq__`` and ``__hash__`` (the same tuples compared and
hashed, ``NotImplemented`` for another class) and a frozen class's ``__setattr__`` and
``__delattr__`` (the same :class:`~dataclasses.FrozenInstanceError`). The one difference:
the ``__init__`` of a frozen record is the one dataclass makes for an unfrozen class, so its
``__setattr__`` lets a field be set while it is not yet set (each field once, as ``__init__``
sets them), 0.3 us more a field. The class is a dataclass like any other
(:func:`~dataclasses.fields`, :func:`~dataclasses.replace`, :func:`~dataclasses.asdict`).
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
    """``dataclasses.dataclass(frozen=frozen, eq=eq)`` with only its ``__init__`` compiled
    (the module's docstring).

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
        if frozen and ("__setattr__" in own or "__delattr__" in own):
            raise TypeError(f"a frozen record may not define __setattr__ nor __delattr__: "
                            f"{cls.__qualname__}")
        made = dataclasses.dataclass(repr=False, eq=False)(cls)
        fields = dataclasses.fields(made)  # type: ignore[arg-type]
        if frozen:
            names = frozenset(f.name for f in fields)
            _add(made, "__setattr__", _frozen_setattr(made, names))
            _add(made, "__delattr__", _frozen_delattr(made, names))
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


def _frozen_setattr(owner: type[Any], names: frozenset[str]) -> Callable[[Any, str, Any], None]:
    """A frozen dataclass's ``__setattr__``, but for the assignments of its ``__init__``: a
    field not yet set may be set (once), as the (unfrozen) ``__init__`` dataclass made does."""
    def __setattr__(self: Any, name: str, value: Any) -> None:
        if name in names:
            if name in self.__dict__:
                raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}")
        elif owner is type(self):
            raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}")
        super(owner, self).__setattr__(name, value)

    return __setattr__


def _frozen_delattr(owner: type[Any], names: frozenset[str]) -> Callable[[Any, str], None]:
    """A frozen dataclass's ``__delattr__``."""
    def __delattr__(self: Any, name: str) -> None:
        if owner is type(self) or name in names:
            raise dataclasses.FrozenInstanceError(f"cannot delete field {name!r}")
        super(owner, self).__delattr__(name)

    return __delattr__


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
