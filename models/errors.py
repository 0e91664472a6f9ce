"""The one error hierarchy of worldplan; the service maps it to HTTP problem responses."""


class WorldplanError(Exception):
    """Base class of every error worldplan raises on purpose."""


class InvalidArgument(WorldplanError, ValueError):
    """A field has a value the core cannot accept; the message names the field and the value."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field}={_short(value)!s}: {reason}")

    def __reduce__(self):  # pickled whole: errors cross into the service from agent processes
        return type(self), (self.field, self.value, self.reason)


class NotFound(WorldplanError, KeyError):
    """A named thing (an agent, say) does not exist."""

    def __init__(self, kind: str, name: str) -> None:
        self.kind, self.name = kind, name
        super().__init__(f"{kind} {name!r} not found")

    def __str__(self) -> str:
        return str(self.args[0])

    def __reduce__(self):
        return type(self), (self.kind, self.name)


def _short(value: object, limit: int = 80) -> str:
    """Return `repr(value)` on one line, arrays as lists, cut to `limit` characters."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."
