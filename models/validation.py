"""Input checks shared by the core: each raises `InvalidArgument` naming the field and the value."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from worldplan.models.errors import InvalidArgument

MAX_VALUE = 1e12
"""The largest magnitude of a number that enters learning (states, actions, reinforcements,
targets, bounds). Its square summed over the largest replay (2e5 rows) is about 2e29, far
inside float64's 1.8e308, so no normaliser, loss or energy built from such numbers overflows."""
MAX_WEIGHT = 1e6
"""The largest magnitude of an imported network weight: a weight times a normalised input
(at most about sqrt(replay size)) times 256 units stays near 1e11."""


def positive_int(field: str, value: Any, *, maximum: int | None = None) -> int:
    """Check that `value` is an integer >= 1 (and <= `maximum`) and return it."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise InvalidArgument(field, value, "must be an integer >= 1")
    if maximum is not None and value > maximum:
        raise InvalidArgument(field, value, f"must be at most {maximum}")
    return int(value)


def non_negative_int(field: str, value: Any) -> int:
    """Check that `value` is an integer >= 0 and return it."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise InvalidArgument(field, value, "must be an integer >= 0")
    return int(value)


def finite_float(
    field: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    bound: float = MAX_VALUE,
) -> float:
    """Check that `value` is a finite real number inside [low, high] and within +-`bound`,
    and return it."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise InvalidArgument(field, value, "must be a number")
    try:
        number = float(value)
    except OverflowError as exc:  # an int beyond float's range
        raise InvalidArgument(field, value, f"must lie within +-{bound:g}") from exc
    if not math.isfinite(number):
        raise InvalidArgument(field, value, "must be finite")
    if abs(number) > bound:
        raise InvalidArgument(field, value, f"must lie within +-{bound:g}")
    if low is not None and number < low:
        raise InvalidArgument(field, value, f"must be >= {low}")
    if high is not None and number > high:
        raise InvalidArgument(field, value, f"must be <= {high}")
    return number


def choice(field: str, value: Any, options: Sequence[str]) -> str:
    """Check that `value` is one of `options` and return it."""
    if value not in options:
        raise InvalidArgument(field, value, f"must be one of {', '.join(options)}")
    return value


def array(
    field: str, value: Any, shape: tuple[int, ...], *, bound: float = MAX_VALUE
) -> NDArray[np.float64]:
    """Convert `value` to a float64 array of exactly `shape` (a scalar fits shape (1,)) whose
    entries are finite and within +-`bound`."""
    if (
        type(value) is np.ndarray
        and value.dtype == np.float64
        and value.shape == shape
        and _within(value, bound)
    ):
        return value  # the hot path: already a clean array
    try:
        result = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InvalidArgument(field, value, "must be an array of numbers") from exc
    if result.shape != shape:
        if result.size == math.prod(shape) and result.ndim <= 1 and len(shape) == 1:
            result = result.reshape(shape)
        else:
            raise InvalidArgument(field, value, f"must have shape {shape}, got {result.shape}")
    _check_range(field, value, result, bound)
    return result


def rows(field: str, value: Any, width: int) -> NDArray[np.float64]:
    """Convert `value` to an (n, width) float64 array of finite entries within +-MAX_VALUE; a
    single row of length width fits."""
    if (
        type(value) is np.ndarray
        and value.dtype == np.float64
        and value.shape[-1:] == (width,)
        and value.ndim <= 2
        and _within(value, MAX_VALUE)
    ):
        return value.reshape(-1, width)  # the hot path: already a clean array
    try:
        result = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InvalidArgument(field, value, "must be an array of numbers") from exc
    if result.ndim == 1 and result.size == width:
        result = result.reshape(1, width)
    if result.ndim != 2 or result.shape[1] != width or result.shape[0] < 1:
        raise InvalidArgument(field, value, f"must have shape (n, {width}), got {result.shape}")
    _check_range(field, value, result, MAX_VALUE)
    return result


def _within(values: NDArray[np.float64], bound: float) -> bool:
    """Whether every entry is finite and within +-bound (NaN fails the comparison)."""
    return values.size == 0 or bool(np.abs(values).max() <= bound)


def _check_range(field: str, value: Any, result: NDArray[np.float64], bound: float) -> None:
    if not np.all(np.isfinite(result)):
        raise InvalidArgument(field, value, "must contain only finite numbers (no NaN or inf)")
    if not _within(result, bound):
        raise InvalidArgument(field, value, f"must lie within +-{bound:g}")
