"""Output folders that appear whole or not at all.

Every writer of a results folder (a run, a batch's dask unpacking, the report, the paper
reproduction, the stress sweep) writes into a hidden sibling ``.NAME.partial-PID-HEX`` and renames
it into place at the end; a previous folder of the same name is moved aside first and deleted
only once the new one is in place. An interrupted or failed writer leaves the old folder as it
was. The PID in the name lets a later batch recognise the work folders of processes that died
(:data:`PARTIAL_NAME`).
"""

from __future__ import annotations

import os
import re
import shutil
import uuid
from pathlib import Path

__all__ = ["PARTIAL_NAME", "partial_sibling", "swap_into_place"]

#: the name of a work folder: ``.NAME.partial-PID-HEX`` (group 1: the writer's process id)
PARTIAL_NAME = re.compile(r"^\..+\.partial-(\d+)-[0-9a-f]{8}$")


def partial_sibling(final: Path) -> Path:
    """Create (with missing parents) and return the hidden work folder next to ``final``.

    Raises OSError; the caller turns it into its own one-line error."""
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".{final.name}.partial-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    return tmp


def swap_into_place(tmp: Path, final: Path) -> None:
    """Rename ``tmp`` to ``final``. An existing ``final`` is moved aside first, moved back if the
    rename fails (or is interrupted), and deleted once the new folder is in place."""
    if not final.exists():
        os.replace(tmp, final)
        return
    old = final.with_name(f".{final.name}.old-{uuid.uuid4().hex[:8]}")
    os.replace(final, old)
    try:
        os.replace(tmp, final)
    except BaseException:
        os.replace(old, final)
        raise
    shutil.rmtree(old, ignore_errors=True)
