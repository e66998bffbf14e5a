"""Small file helpers shared by the file formats: atomic writes and YAML loading with clear errors."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import yaml

from laserkit.errors import InputError

__all__ = ["atomic_write_bytes", "atomic_write_text", "load_yaml_mapping", "dump_yaml"]


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically: a crash never leaves a partial file behind.

    The file gets the permissions a plain ``open(path, "w")`` would give (mkstemp's temporary
    file is owner-only)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return p


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def load_yaml_mapping(path: str | os.PathLike[str], what: str = "file") -> dict[str, Any]:
    """Load a YAML file whose top level is a mapping.

    Raises
    ------
    InputError
        Naming the file: missing, unreadable, not YAML, or not a mapping.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{p}: {what} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read {what}: {exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"{p}: not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise InputError(f"{p}: expected a YAML mapping at the top level, got {type(data).__name__}")
    return data


def dump_yaml(data: Any) -> str:
    """YAML text with keys in insertion order and short lists inline."""
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
