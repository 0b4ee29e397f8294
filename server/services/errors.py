"""The request errors, under the name services and the tests outside the server import them by: see server.errors."""

from __future__ import annotations

from server.errors import ConflictError, InvalidInputError, NotFoundError, ServiceError

__all__ = ["ConflictError", "InvalidInputError", "NotFoundError", "ServiceError"]
