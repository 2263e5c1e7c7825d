"""The branch-free primitives (quadmodel/xmath.py) and their numpy stand-ins
(quadmodel/arraymode.py): the same value, bit for bit, for every element."""

from __future__ import annotations

import math

import numpy as np

from quadmodel import arraymode, xmath

RNG = np.random.default_rng(6)
X = np.concatenate((RNG.normal(0.0, 3.0, 400), [0.0, -0.0, 1.0, -1.0, 1e300, -1e300, math.inf, -math.inf]))
Y = RNG.permutation(X)


def _same(a, b) -> bool:
    return np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float), equal_nan=True)


def test_scalar_primitives_are_the_builtins_they_replace():
    for x, y in zip(X.tolist(), Y.tolist()):
        assert xmath.fmin(x, y) == min(x, y) and xmath.fmax(x, y) == max(x, y)
        assert xmath.where(x > y, x, y) == (x if x > y else y)
        assert xmath.clamp(x, -1.0, 1.0) == (1.0 if x > 1.0 else -1.0 if x < -1.0 else x)
        assert xmath.both(x > 0, y > 0) == (x > 0 and y > 0) and xmath.either(x > 0, y > 0) == (x > 0 or y > 0)
    assert xmath.count(True) == 1 and xmath.count(False) == 0 and xmath.negate(False) is True


def test_array_primitives_give_each_scalar_result():
    A = arraymode.XMATH
    finite = np.isfinite(X) & np.isfinite(Y)  # NaN-free inputs: where numpy and min/max agree
    x, y = X[finite], Y[finite]
    xs, ys = x.tolist(), y.tolist()
    assert _same(A["fmin"](x, y), [xmath.fmin(a, b) for a, b in zip(xs, ys)])
    assert _same(A["fmax"](x, y), [xmath.fmax(a, b) for a, b in zip(xs, ys)])
    assert _same(A["clamp"](x, -1.0, 1.0), [xmath.clamp(a, -1.0, 1.0) for a in xs])
    assert _same(A["where"](x > y, x, 0.0), [xmath.where(a > b, a, 0.0) for a, b in zip(xs, ys)])
    assert A["anyof"](x > 1e299) and not A["anyof"](x > 1e301) and A["allof"](x < 1e301) and not A["allof"](x > 0)
    assert A["anyof"](True) and not A["allof"](np.bool_(False))
    assert list(A["count"](x > 0)) == [xmath.count(a > 0) for a in xs]


def test_array_math_matches_the_c_library_bit_for_bit():
    M = arraymode.ARRAY_MATH
    x = X[np.isfinite(X)] / 1e300 * 3.0 + RNG.normal(0.0, 1.0, np.isfinite(X).sum())
    s = np.clip(x / 4.0, -1.0, 1.0)
    for name, arg in (("tanh", x), ("asin", s), ("tan", x), ("sqrt", np.abs(x)), ("sin", x), ("cos", x)):
        assert _same(getattr(M, name)(arg), [getattr(math, name)(v) for v in arg.tolist()]), name
    y = RNG.permutation(x)
    assert _same(M.atan2(x, y), [math.atan2(a, b) for a, b in zip(x.tolist(), y.tolist())])
    assert M.tanh(0.5) == math.tanh(0.5) and M.atan2(1.0, 2.0) == math.atan2(1.0, 2.0)  # plain floats pass through
