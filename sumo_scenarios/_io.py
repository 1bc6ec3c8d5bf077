"""Small helpers of the lowest layer: atomic writes, number formatting, unknown keys, the CLI frame.

``controller`` imports :func:`unknown_key` from here too (never the reverse).
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
import tempfile
from pathlib import Path
from typing import Callable, Collection, Iterable, Sequence

from .errors import ScenarioError


def check_output(path: Path, overwrite: bool) -> None:
    """Refuse to clobber an existing file unless ``overwrite``."""
    if path.exists() and not overwrite:
        raise ScenarioError(f"{path}: output file exists (use --overwrite / overwrite=True)")
    if not path.parent.is_dir():
        raise ScenarioError(f"{path}: output directory {path.parent} does not exist")


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same directory and a rename."""
    atomic_write_texts([(Path(path), text)])


def atomic_write_texts(files: Iterable[tuple[Path, str]]) -> None:
    """Write each ``(path, text)`` to a temporary file beside ``path``, then rename them all:
    a failure while writing leaves none of the outputs half-written."""
    staged: list[tuple[str, Path]] = []
    try:
        for path, text in files:
            path = Path(path)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(path.parent))
            staged.append((tmp, path))
            with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as handle:
                handle.write(text)
            os.chmod(tmp, 0o666 & ~_umask())
        for tmp, path in staged:
            os.replace(tmp, path)
    finally:
        for tmp, _path in staged:
            if os.path.exists(tmp):
                os.unlink(tmp)


def unknown_key(data: Iterable[str], known: Collection[str] | type) -> str | None:
    """The first (in sorted order) key of ``data`` not in ``known``, or None if all are known.

    ``known`` is a collection of names or a dataclass (its field names). The caller words the
    error, naming its file or option.
    """
    if isinstance(known, type) and dataclasses.is_dataclass(known):
        known = {f.name for f in dataclasses.fields(known)}
    unknown = sorted(set(data) - set(known))
    return unknown[0] if unknown else None


def fmt(value: float, digits: int = 2) -> str:
    """Deterministic fixed-point formatting (no '-0.00')."""
    text = f"{value:.{digits}f}"
    if text.startswith("-") and float(text) == 0.0:
        text = text[1:]
    return text


def cli_parser(prog: str, description: str) -> tuple[argparse.ArgumentParser, argparse._SubParsersAction]:
    """The parser of a ``sumo_scenarios`` command (``-v/--verbose``) and its required sub-commands."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("-v", "--verbose", action="store_true")
    return parser, parser.add_subparsers(dest="command", required=True)


def run_cli(parser: argparse.ArgumentParser, argv: Sequence[str] | None,
            command: Callable[[argparse.Namespace], Iterable[Path | str]]) -> int:
    """The shared ``main``: parse ``argv``, set up logging (DEBUG with ``-v``, else WARNING), run
    ``command(args)`` and print the files it returns, one a line. Exit code 0; 2 after a
    :class:`ScenarioError` (one ``error: ...`` line on stderr), as after a usage error."""
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s: %(message)s")
    try:
        for path in command(args):
            print(path)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
