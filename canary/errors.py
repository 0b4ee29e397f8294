"""Errors the CLI and SDK report to a person as one line."""


class CanaryError(Exception):
    """A failure with a message meant for the user (bad input, server unreachable, …)."""


class ServerError(CanaryError):
    """The server answered with an error; the message carries its detail."""

    def __init__(self, message: str, *, status: int | None = None) -> None:
        super().__init__(message)
        self.status = status
