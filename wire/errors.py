"""The wire layer's one exception: a payload or key that does not follow the protocol."""

from __future__ import annotations

__all__ = ["ProtocolError"]


class ProtocolError(ValueError):
    """A payload or key that does not follow the protocol.

    Attributes
    ----------
    field : str
        Dotted path of the offending field (``""`` for the whole message).
    """

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"{field}: {message}" if field else message)
