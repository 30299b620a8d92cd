"""Small file helpers every command uses: atomic writes, hashes, TOML.

Outputs are written to a temporary file in the target's folder and renamed over it, so a crash
never leaves a half-written file, and an existing output is replaced only when asked.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, BinaryIO

import tomli_w

from logtools.errors import ConfigError


def sha256_file(path: str | os.PathLike[str], chunk_bytes: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        while chunk := stream.read(chunk_bytes):
            digest.update(chunk)
    return digest.hexdigest()


def check_output_path(path: str | os.PathLike[str], force: bool, inputs: tuple[Path, ...] = ()) -> Path:
    """Refuse to overwrite an existing output without ``force``, and never write into an input."""
    target = Path(path)
    resolved = target.resolve()
    for source in inputs:
        if Path(source).resolve() == resolved:
            raise FileExistsError(f"{target}: is one of the inputs; refusing to write into an input")
    if target.exists() and not force:
        raise FileExistsError(f"{target}: exists; pass --force to replace it")
    return target


def atomic_write(path: str | os.PathLike[str], write: Callable[[BinaryIO], None]) -> Path:
    """Call ``write(stream)`` on a temporary file beside ``path``, then rename it over ``path``."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        # mkstemp creates the file 0600; an output gets the permissions an ordinary open() would give.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        with os.fdopen(handle, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, target)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return target


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    return atomic_write(path, lambda stream: stream.write(data))  # type: ignore[arg-type, return-value]


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def read_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse a TOML file; a syntax error becomes a one-line ConfigError naming file and position."""
    try:
        with open(path, "rb") as stream:
            return tomllib.load(stream)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None


def write_toml(path: str | os.PathLike[str], data: Mapping[str, Any], header: str = "") -> Path:
    """Write ``data`` as TOML atomically; ``header`` lines are prefixed as comments."""
    comment = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines())
    return atomic_write_text(path, comment + tomli_w.dumps(dict(data)))
