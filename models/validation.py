"""Input checks shared by the core: each raises `InvalidArgument` naming the field and the value."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from models.errors import InvalidArgument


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
    field: str, value: Any, *, low: float | None = None, high: float | None = None
) -> float:
    """Check that `value` is a finite real number inside [low, high] and return it."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise InvalidArgument(field, value, "must be a number")
    number = float(value)
    if not math.isfinite(number):
        raise InvalidArgument(field, value, "must be finite")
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


def array(field: str, value: Any, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """Convert `value` to a finite float64 array of exactly `shape` (a scalar fits shape (1,))."""
    if (
        type(value) is np.ndarray
        and value.dtype == np.float64
        and value.shape == shape
        and np.isfinite(value).all()
    ):
        return value  # the hot path: already a clean array
    try:
        result = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidArgument(field, value, "must be an array of numbers") from exc
    if result.shape != shape:
        if result.size == math.prod(shape) and result.ndim <= 1 and len(shape) == 1:
            result = result.reshape(shape)
        else:
            raise InvalidArgument(field, value, f"must have shape {shape}, got {result.shape}")
    if not np.all(np.isfinite(result)):
        raise InvalidArgument(field, value, "must contain only finite numbers (no NaN or inf)")
    return result


def rows(field: str, value: Any, width: int) -> NDArray[np.float64]:
    """Convert `value` to a finite (n, width) float64 array; a single row of length width fits."""
    if (
        type(value) is np.ndarray
        and value.dtype == np.float64
        and value.shape[-1:] == (width,)
        and value.ndim <= 2
        and np.isfinite(value).all()
    ):
        return value.reshape(-1, width)  # the hot path: already a clean array
    try:
        result = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidArgument(field, value, "must be an array of numbers") from exc
    if result.ndim == 1 and result.size == width:
        result = result.reshape(1, width)
    if result.ndim != 2 or result.shape[1] != width or result.shape[0] < 1:
        raise InvalidArgument(field, value, f"must have shape (n, {width}), got {result.shape}")
    if not np.all(np.isfinite(result)):
        raise InvalidArgument(field, value, "must contain only finite numbers (no NaN or inf)")
    return result
