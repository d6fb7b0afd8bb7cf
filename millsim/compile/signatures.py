"""numba argument types as JSON, and back: the compile plan's signatures and the shared kernels'
slot names (millsim.compile.jit) are written with them."""
from __future__ import annotations

import numpy as np


def encode_type(t) -> object:
    """A numba argument type as JSON: "float64", ["array", "int64", 2, "C", readonly], ["literal", 3], ..."""
    from numba.core import types

    if isinstance(t, types.IntegerLiteral):  # a constant's own overload (jit.njit's literal helpers)
        return ["literal", int(t.literal_value)]
    if isinstance(t, types.BooleanLiteral):
        return ["literal", bool(t.literal_value)]
    if isinstance(t, types.Array):
        return ["array", str(np.dtype(str(t.dtype))), t.ndim, t.layout, not t.mutable]
    if isinstance(t, types.UniTuple):
        return ["unituple", encode_type(t.dtype), t.count]
    if isinstance(t, types.Tuple):
        return ["tuple", [encode_type(x) for x in t.types]]
    if isinstance(t, (types.Integer, types.Float, types.Boolean)) and not isinstance(t, types.Literal):
        return str(np.dtype(str(t)))
    raise TypeError(f"no JSON form for numba type {t!r}")


def decode_type(x):
    """The inverse of encode_type."""
    import numba
    from numba.core import types

    if isinstance(x, str):
        return numba.from_dtype(np.dtype(x))
    kind = x[0]
    if kind == "literal":
        return types.BooleanLiteral(x[1]) if isinstance(x[1], bool) else types.IntegerLiteral(x[1])
    if kind == "array":
        return types.Array(numba.from_dtype(np.dtype(x[1])), x[2], x[3], readonly=x[4])
    if kind == "unituple":
        return types.UniTuple(decode_type(x[1]), x[2])
    if kind == "tuple":
        return types.Tuple([decode_type(y) for y in x[1]])
    raise ValueError(f"unknown type kind {kind!r} in a compile plan")
