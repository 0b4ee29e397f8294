"""The errors the server raises for a request it refuses; the app maps each to one HTTP status.

At the bottom of the server (it imports nothing), so metric storage, the queue and the services all raise
the same errors, and routers stay thin.
"""

from __future__ import annotations


class ServiceError(Exception):
    """A request the service refuses, with a message that says why."""

    status_code = 400


class NotFoundError(ServiceError):
    """An id that names nothing stored."""

    status_code = 404

    def __init__(self, kind: str, ident: object) -> None:
        super().__init__(f"{kind} {ident} not found")
        self.kind = kind
        self.ident = ident


class ConflictError(ServiceError):
    """A request that the current state does not allow (a lost lease, a finished job)."""

    status_code = 409


class InvalidInputError(ServiceError):
    """A well-formed request whose content is wrong; `loc` names the field like pydantic does."""

    status_code = 422

    def __init__(self, message: str, *, loc: tuple[str | int, ...] = ()) -> None:
        super().__init__(message)
        self.loc = loc
