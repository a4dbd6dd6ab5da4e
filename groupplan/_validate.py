"""Argument checks shared by the public functions (one place, one wording)."""

import math
import numbers

import numpy as np

from .errors import InputError

#: Largest magnitude accepted for any number that describes a mission (lengths, times, gains).
#: Far beyond any real workspace, far below where squares and products overflow float64.
MAX_MAGNITUDE = 1e9
#: Feedback gains (per second) are at most this (a mission file's and the command line's alike).
MAX_GAIN = 1e6


def check_choice(value, choices, name):
    """Return ``value`` if it is one of ``choices``; raise InputError otherwise."""
    if not isinstance(value, str) or value not in choices:
        raise InputError(f"{name} must be one of {', '.join(repr(c) for c in choices)}; got {value!r}")
    return value


def as_float_array(x, name, *, key=None):
    """``x`` as a float ndarray; complex, object and string input are refused, not truncated."""
    try:
        arr = np.asarray(x)
    except ValueError as exc:  # ragged nested lists
        raise InputError(f"{name} must be a rectangular array of numbers; got rows of different lengths",
                         key=key) from exc
    if arr.dtype.kind == "c":
        raise InputError(f"{name} must be real; got complex values (imaginary parts are not dropped silently)",
                         key=key)
    if arr.dtype.kind == "b":
        raise InputError(f"{name} must be numeric; got booleans", key=key)
    try:
        return np.asarray(arr, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be numeric; got {type(x).__name__}", key=key) from exc


def as_positions(q, name="q", *, min_robots=None, check_finite=True, dims=(2, 3)):
    """Robot positions as a float (N, d) array, d in ``dims``, finite, N >= d + 1.

    ``check_finite=False`` leaves the finiteness check to the caller, who must call
    :func:`check_finite_positions` when a sum over ``q`` (which propagates NaN and inf) is not
    finite: the hot path then saves a full pass over the array.
    """
    try:
        arr = as_float_array(q, name)
    except InputError as exc:
        raise InputError(f"{name} must be a numeric (N, d) array: {str(exc).split(': ', 1)[-1]}") from exc
    if arr.ndim != 2 or arr.shape[1] not in dims:
        shapes = " or ".join(f"(N, {d})" for d in dims)
        raise InputError(f"{name} must have shape {shapes}; got {arr.shape}")
    n, d = arr.shape
    need = d + 1 if min_robots is None else min_robots
    if n < need:
        raise InputError(f"{name} must have shape (N, {d}) with N >= {need} robots; got {arr.shape}")
    if check_finite:
        check_finite_positions(arr, name)
    return arr


def check_finite_positions(arr, name="q"):
    """Raise InputError naming the first non-finite entry of an (N, d) array."""
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise InputError(f"{name} must be finite; got {arr[bad[0], bad[1]]} at robot {bad[0]}, coordinate {bad[1]}")


def as_vector(x, size, name):
    """A finite float vector of exactly ``size`` entries."""
    arr = as_float_array(x, name) if not isinstance(x, np.ndarray) or x.dtype != float else x
    if arr.shape != (size,):
        raise InputError(f"{name} must have shape ({size},); got {arr.shape}")
    # a sum of a few floats propagates NaN and inf; only if it is not finite look closer
    if not math.isfinite(sum(arr.tolist())) and not np.isfinite(arr).all():
        raise InputError(f"{name} must be finite; got {arr.tolist()}")
    return arr


def as_real(x, name, *, key=None, low=None, high=None, low_open=False, allow_none=False, limit=MAX_MAGNITUDE):
    """A finite real number within ``[low, high]`` (``low_open``: strictly above low) and
    ``|x| <= limit``. Booleans, strings, complex numbers and NaN are refused."""
    if x is None and allow_none:
        return None
    if isinstance(x, bool) or not isinstance(x, (numbers.Real, np.floating, np.integer)):
        raise InputError(f"{name} must be a number; got {x!r}", key=key)
    val = float(x)
    if not math.isfinite(val):
        raise InputError(f"{name} must be a finite number; got {val}", key=key)
    if limit is not None and abs(val) > limit:
        raise InputError(f"{name} must have magnitude <= {limit:g}; got {val:g}", key=key)
    if low is not None and (val <= low if low_open else val < low):
        raise InputError(f"{name} must be {'>' if low_open else '>='} {low:g}; got {val:g}", key=key)
    if high is not None and val > high:
        raise InputError(f"{name} must be <= {high:g}; got {val:g}", key=key)
    return val


def as_positive(x, name, *, allow_zero=False, key=None, limit=MAX_MAGNITUDE):
    """A finite positive float (``allow_zero``: non-negative)."""
    return as_real(x, name, key=key, low=0.0, low_open=not allow_zero, limit=limit)


def as_whole(x, name, *, key=None, low=None, high=None):
    """A whole number (an int, never a float such as 20.0) within ``[low, high]``."""
    if isinstance(x, bool) or not isinstance(x, (numbers.Integral, np.integer)):
        raise InputError(f"{name} must be a whole number; got {x!r}", key=key)
    val = int(x)
    if low is not None and val < low:
        raise InputError(f"{name} must be >= {low}; got {val}", key=key)
    if high is not None and val > high:
        raise InputError(f"{name} must be <= {high:,} (a documented limit); got {val:,}", key=key)
    return val


def as_array(x, shape, name, *, key=None, limit=MAX_MAGNITUDE):
    """A finite float array of the given shape (``None`` entries in ``shape`` are free),
    every entry of magnitude <= ``limit``."""
    arr = as_float_array(x, name, key=key)
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise InputError(f"{name} must have shape {want}; got {arr.shape}", key=key)
    if not np.isfinite(arr).all():
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise InputError(f"{name} must be finite; got {arr[bad]} at index {list(bad)}", key=key)
    if limit is not None and arr.size and np.abs(arr).max() > limit:
        bad = tuple(int(i) for i in np.unravel_index(np.argmax(np.abs(arr)), arr.shape))
        raise InputError(f"{name} must have magnitude <= {limit:g}; got {arr[bad]:g} at index {list(bad)}", key=key)
    return arr


def check_keywords(given, allowed, where):
    """Reject unknown keyword names (a misspelt option is an error, never ignored)."""
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise InputError(f"{where}: unknown option(s) {unknown}; expected some of {sorted(allowed)}")
