"""The API token: generated once into the data dir, required (in constant-time comparison) on every write."""

from __future__ import annotations

import hmac
import os
import secrets
from pathlib import Path
from typing import Annotated

from fastapi import HTTPException, Request, Security, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from server.deps import TokenDep

TOKEN_FILE = "token"


def token_path(data_dir: Path) -> Path:
    """Where a data directory keeps its API token."""
    return data_dir / TOKEN_FILE


def load_or_create_token(data_dir: Path) -> str:
    """The data dir's token, generated on first use and stored readable by the owner only."""
    path = token_path(data_dir)
    if path.exists():
        token = path.read_text().strip()
        if token:
            return token
    data_dir.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(32)
    # O_EXCL + 0600 at creation: the token is never world-readable, not even for an instant.
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(token + "\n")
    os.replace(tmp, path)
    return path.read_text().strip()


def resolve_token(data_dir: Path, configured: str | None) -> str:
    """The token the server enforces: the configured one (CANARY_TOKEN) or the data dir's."""
    if configured:
        return configured
    return load_or_create_token(data_dir)


# Declares the scheme in the OpenAPI document, so a client (or a fuzzer) knows which operations take the
# token; require_token reads the header itself, to say whether it is missing, malformed or wrong.
BEARER = HTTPBearer(
    auto_error=False, scheme_name="token", description="the server's API token (`canary token` prints it)"
)


def require_token(
    request: Request,
    expected: TokenDep,
    _declared: Annotated[HTTPAuthorizationCredentials | None, Security(BEARER)] = None,
) -> None:
    """FastAPI dependency for writes: `Authorization: Bearer <token>` must carry the server's token."""
    header = request.headers.get("authorization")
    if not header:
        raise HTTPException(
            status_code=status.HTTP_401_UNAUTHORIZED,
            detail="missing token: send 'Authorization: Bearer <token>' (canary token prints it)",
            headers={"WWW-Authenticate": "Bearer"},
        )
    scheme, _, supplied = header.partition(" ")
    if scheme.lower() != "bearer" or not supplied.strip():
        raise HTTPException(
            status_code=status.HTTP_401_UNAUTHORIZED,
            detail="malformed Authorization header: expected 'Bearer <token>'",
            headers={"WWW-Authenticate": "Bearer"},
        )
    if not hmac.compare_digest(supplied.strip().encode(), expected.encode()):
        raise HTTPException(
            status_code=status.HTTP_401_UNAUTHORIZED,
            detail="invalid token",
            headers={"WWW-Authenticate": "Bearer"},
        )
