"""Output folders that appear whole or not at all.

Every writer of a results folder (a run, a batch's dask unpacking, the report, the paper
reproduction, the stress sweep) writes into a hidden sibling ``.NAME.partial-HOST-PID-HEX`` and
renames it into place at the end; a previous folder of the same name is moved aside first and
deleted only once the new one is in place. An interrupted or failed writer leaves the old folder
as it was. Host and PID in the name let a later batch on the same machine recognise the work
folders of processes that died (:data:`PARTIAL_NAME`, :func:`this_host`); on a shared file
system another machine's folders are never taken for dead.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import socket
import threading
import uuid
from pathlib import Path
from typing import Iterator

__all__ = ["PARTIAL_NAME", "partial_sibling", "signals_deferred", "swap_into_place", "this_host"]

#: the name of a work folder: ``.NAME.partial-HOST-PID-HEX`` (groups: host, the writer's pid)
PARTIAL_NAME = re.compile(r"^\..+\.partial-([A-Za-z0-9]+)-(\d+)-[0-9a-f]{8}$")


def this_host() -> str:
    """This machine's name as it appears in work-folder names (letters and digits only)."""
    return re.sub(r"[^A-Za-z0-9]", "", socket.gethostname())[:40] or "host"


def partial_sibling(final: Path) -> Path:
    """Create (with missing parents) and return the hidden work folder next to ``final``.

    Raises OSError; the caller turns it into its own one-line error."""
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".{final.name}.partial-{this_host()}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    return tmp


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """Note SIGINT and SIGTERM instead of acting on them, and deliver the first one on exit (main
    thread only; an ignored signal stays ignored). The renames of a swap then happen both or
    neither: a Ctrl-C between them cannot strand the old folder under its hidden name."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    noted: list[int] = []
    previous: dict[int, object] = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(sig) not in (signal.SIG_IGN, None):
                previous[sig] = signal.signal(sig, lambda signum, frame: noted.append(signum))
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if noted:                     # the interrupt wins over an error of the body
            signal.raise_signal(noted[0])


def swap_into_place(tmp: Path, final: Path) -> None:
    """Rename ``tmp`` to ``final``. An existing ``final`` is moved aside first, moved back if the
    rename fails, and deleted once the new folder is in place. Signals wait until the renames
    are done."""
    with signals_deferred():
        if not final.exists():
            os.replace(tmp, final)
            return
        old = final.with_name(f".{final.name}.old-{uuid.uuid4().hex[:8]}")
        os.replace(final, old)
        try:
            os.replace(tmp, final)
        except OSError:
            os.replace(old, final)
            raise
        shutil.rmtree(old, ignore_errors=True)
