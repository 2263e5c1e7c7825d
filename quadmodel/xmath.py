"""Branch-free primitives for the math modules, so that one source runs two ways: on plain
floats (compiled by mypyc, one scenario) and on numpy arrays over scenarios (the batch
simulator, quadmodel/arraymode.py, swaps these names for the numpy ones).

A branch written `where(c, a, b)` computes both sides: the side not taken must not raise
(guard its divisors), and it costs its arithmetic on the scalar path too. Where a whole
block applies to few scenarios, `anyof(mask)` skips it (for one scenario: the mask itself).
"""

from __future__ import annotations


def where(c: bool, a: float, b: float) -> float:
    """a where c holds, else b (numpy.where over arrays)."""
    return a if c else b


def wherei(c: bool, a: int, b: int) -> int:
    """where() for integer counters."""
    return a if c else b


def fmin(a: float, b: float) -> float:
    """The smaller of two (numpy.minimum over arrays); b if a is NaN, like min(a, b)."""
    return b if b < a else a


def fmax(a: float, b: float) -> float:
    """The larger of two (numpy.maximum over arrays)."""
    return b if b > a else a


def clamp(x: float, lo: float, hi: float) -> float:
    """lo if x < lo, hi if x > hi, else x (NaN stays NaN)."""
    return lo if x < lo else hi if x > hi else x


def both(a: bool, b: bool) -> bool:
    return a and b


def either(a: bool, b: bool) -> bool:
    return a or b


def negate(a: bool) -> bool:
    return not a


def count(c: bool) -> int:
    """1 where c holds, else 0 (an integer array over scenarios)."""
    return 1 if c else 0


def anyof(c: bool) -> bool:
    """Whether c holds for some scenario (for one scenario: c)."""
    return c


def allof(c: bool) -> bool:
    """Whether c holds for every scenario (for one scenario: c)."""
    return c
