"""Flat state dictionaries: every object saves its numbers under a key prefix."""

from __future__ import annotations

from typing import Any


def prefixed(prefix: str, state: dict[str, Any]) -> dict[str, Any]:
    """`state` with every key prefixed by `prefix`."""
    return {f"{prefix}{key}": value for key, value in state.items()}


def section(state: dict[str, Any], prefix: str) -> dict[str, Any]:
    """The entries of `state` under `prefix`, with the prefix removed."""
    return {key[len(prefix) :]: value for key, value in state.items() if key.startswith(prefix)}
