"""Small file helpers: atomic writes, XML escaping, number formatting."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import ScenarioError


def check_output(path: Path, overwrite: bool) -> None:
    """Refuse to clobber an existing file unless ``overwrite``."""
    if path.exists() and not overwrite:
        raise ScenarioError(f"{path}: output file exists (use --overwrite / overwrite=True)")
    if not path.parent.is_dir():
        raise ScenarioError(f"{path}: output directory {path.parent} does not exist")


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same directory and a rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(path.parent))
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as handle:
            handle.write(text)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def fmt(value: float, digits: int = 2) -> str:
    """Deterministic fixed-point formatting (no '-0.00')."""
    text = f"{value:.{digits}f}"
    if text.startswith("-") and float(text) == 0.0:
        text = text[1:]
    return text


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
