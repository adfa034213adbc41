"""The server's one error type: what it answers a request it cannot serve (``server.app`` maps it)."""
from __future__ import annotations


class ExplorerError(Exception):
    """The request cannot be served as given: the HTTP status (4xx; 503 while the model loads or storage
    fails) and a sentence saying why and what to do."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status
