"""``CodeEnum``: an IntEnum for codes kept in NumPy arrays, whose members NumPy uses without
running Python code, so that a Ctrl-C is never lost inside such an array operation.

NumPy looks up ``__array_ufunc__`` and ``__array_function__`` on the type of every operand
that is not a plain Python scalar, and clears whatever error that lookup raises (the
``TODO[gh-14801]`` in its source). Python 3.11's ``EnumType`` answers a missing class
attribute in Python (``EnumType.__getattr__``), so ``modes == Mode.COVER`` runs bytecode inside
the lookup. A SIGINT handled there raises KeyboardInterrupt, and NumPy clears it, so the
Ctrl-C is gone. That lost 10 and 34 of 1000 SIGINTs to ``serve``'s loop in two runs of
``benchmarks/sigint_delivery.py`` (2026-12-18), and hung a test that stopped ``serve`` with
one. ``CodeEnumType`` answers a missing attribute in C instead: none of 1000 lost.
"""

from __future__ import annotations

from enum import EnumType, IntEnum


class CodeEnumType(EnumType):
    """``EnumType`` whose classes raise AttributeError for a missing attribute without running
    Python code. Members are still found: Python puts each in the class ``__dict__`` (as an
    ``enum.property`` where its name is also an attribute of members, like ``name``)."""

    __getattr__ = type.__getattribute__  # a C slot: no Python frame, no Ctrl-C handled inside


class CodeEnum(IntEnum, metaclass=CodeEnumType):
    """An IntEnum whose members NumPy compares, stores and selects as plain integers would be,
    without running Python code (module docstring)."""
