"""Argument checks shared by the public functions (one place, one wording)."""

import math

import numpy as np

from .errors import InputError

ABSTRACTIONS = ("covariance", "variance")


def check_choice(value, choices, name):
    """Return ``value`` if it is one of ``choices``; raise InputError otherwise."""
    if not isinstance(value, str) or value not in choices:
        raise InputError(
            f"{name} must be one of {', '.join(repr(c) for c in choices)}; got {value!r}"
        )
    return value


def check_abstraction(abstraction):
    return check_choice(abstraction, ABSTRACTIONS, "abstraction")


def check_space(d, abstraction):
    """A valid (d, abstraction) pair: d = 2 or 3, a known abstraction."""
    check_abstraction(abstraction)
    if isinstance(d, bool) or d not in (2, 3):
        raise InputError(f"d must be 2 or 3; got {d!r}")


def as_positions(q, name="q", *, min_robots=None, check_finite=True):
    """Robot positions as a float (N, d) array, d in {2, 3}, finite, N >= d + 1.

    ``check_finite=False`` leaves the finiteness check to the caller, who must call
    :func:`check_finite_positions` when a sum over ``q`` (which propagates NaN and inf) is not
    finite: the hot path then saves a full pass over the array.
    """
    try:
        arr = np.asarray(q, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a numeric (N, d) array; got {type(q).__name__}") from exc
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise InputError(f"{name} must have shape (N, 2) or (N, 3); got {arr.shape}")
    n, d = arr.shape
    need = d + 1 if min_robots is None else min_robots
    if n < need:
        raise InputError(
            f"{name} must have shape (N, {d}) with N >= {need} robots; got {arr.shape}"
        )
    if check_finite:
        check_finite_positions(arr, name)
    return arr


def check_finite_positions(arr, name="q"):
    """Raise InputError naming the first non-finite entry of an (N, d) array."""
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise InputError(
            f"{name} must be finite; got {arr[bad[0], bad[1]]} at robot {bad[0]}, coordinate {bad[1]}"
        )


def as_vector(x, size, name):
    """A finite float vector of exactly ``size`` entries."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a numeric vector of length {size}; got {type(x).__name__}") from exc
    if arr.shape != (size,):
        raise InputError(f"{name} must have shape ({size},); got {arr.shape}")
    # a sum of a few floats propagates NaN and inf; only if it is not finite look closer
    if not math.isfinite(sum(arr.tolist())) and not np.isfinite(arr).all():
        raise InputError(f"{name} must be finite; got {arr.tolist()}")
    return arr


def as_positive(x, name, *, allow_zero=False):
    """A finite positive float."""
    try:
        val = float(x)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a positive number; got {x!r}") from exc
    ok = np.isfinite(val) and (val >= 0 if allow_zero else val > 0)
    if not ok:
        kind = "non-negative" if allow_zero else "positive"
        raise InputError(f"{name} must be a finite {kind} number; got {x!r}")
    return val
