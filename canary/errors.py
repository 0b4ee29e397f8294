"""Errors the CLI and SDK report to a person as one line."""


class CanaryError(Exception):
    """A failure with a message meant for the user (bad input, server unreachable, …)."""


class ServerError(CanaryError):
    """The server answered with an error; the message carries its detail, `detail` the answer's own."""

    def __init__(self, message: str, *, status: int | None = None, detail: object = None) -> None:
        super().__init__(message)
        self.status = status
        self.detail = detail  # e.g. a 422's [{"loc": [...], "msg": ...}], for callers that act on it


class LeaseLost(ServerError):
    """The server says this worker no longer holds the job's lease (409): stop the job without reporting."""


class ServerUnavailable(CanaryError):
    """The server could not be reached, timed out or answered 5xx/429: worth retrying later."""

    def __init__(self, message: str, *, status: int | None = None, retry_after: float | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.retry_after = retry_after
