"""Graphs shared by every agent of the same shape, for as long as some agent still uses them.

Building a chain of model copies and its gradients takes from milliseconds to seconds, so
agents of one shape share one set of graphs (and so one compilation). A process-lifetime
cache would also keep the graphs of every shape ever asked for; these caches forget a shape
once its last agent is gone.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Callable
from functools import wraps
from typing import Any, TypeVar

T = TypeVar("T")


def shared(build: Callable[..., T]) -> Callable[..., T]:
    """Memoise `build` by its (hashable) arguments while some caller holds the result.

    Concurrent calls with the same arguments build once: the others wait for it. The result
    must accept weak references (plain Python objects do)."""
    cache: weakref.WeakValueDictionary = weakref.WeakValueDictionary()
    building: dict[tuple, threading.Lock] = {}
    guard = threading.Lock()

    @wraps(build)
    def get(*args: Any) -> T:
        with guard:
            value = cache.get(args)
            if value is not None:
                return value
            lock = building.setdefault(args, threading.Lock())
        with lock:
            with guard:
                value = cache.get(args)
            if value is None:
                value = build(*args)
                with guard:
                    cache[args] = value
                    building.pop(args, None)
        return value

    get.cache = cache  # type: ignore[attr-defined]  # for tests: what is alive
    get.cache_clear = cache.clear  # type: ignore[attr-defined]
    return get


def owned(build: Callable[..., T]) -> Callable[..., T]:
    """Memoise `build(owner, *args)` on `owner` itself: the results live and die with it
    (a chain's descent and population Functions, say)."""
    name = f"_owned_{build.__module__}.{build.__qualname__}"

    @wraps(build)
    def get(owner: Any, *args: Any) -> T:
        memo = owner.__dict__.get(name)
        if memo is not None and args in memo:
            return memo[args]
        with owner.__dict__.setdefault(f"{name}_lock", threading.Lock()):
            memo = owner.__dict__.setdefault(name, {})
            if args not in memo:  # concurrent callers build once
                memo[args] = build(owner, *args)
            return memo[args]

    return get
