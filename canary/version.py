"""The package's version, in a module of its own so the HTTP client can read it without importing `canary`.

`canary/__init__.py` imports the SDK, which reaches the client; a client reading the version from the
package being initialized would be an import loop. pyproject.toml spells the same version for packaging.
"""

__version__ = "0.1.0"
