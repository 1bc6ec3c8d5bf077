"""How a run folder records paths, and how a reader resolves them (docs/outputs.md, "Recorded paths").

A run writes into a hidden staging folder that is renamed into place (:mod:`controller.runs.staging`),
and whole trees of run folders are renamed or moved later (the paper study, the stress sweep, a user's
``mv``). So ``metrics.json``, ``config.json`` and ``command.txt`` record the files of the run folder
relative to it (``statistics.xml``), and, when the run names a tree root (``RunSpec.tree_root``), the
inputs below that root relative to the run folder (``../../scenarios/cz250/cz250.sumocfg``). Nothing
rewrites a path after staging; a reader joins a relative path to the run folder (:func:`resolve_recorded`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

__all__ = ["record_metrics", "record_paths", "resolve_recorded"]


def _below(path: str, base: str) -> bool:
    return path == base or path.startswith(base if base.endswith(os.sep) else base + os.sep)


def _record_one(value: str, folder: str, staging: str | None, tree_root: str | None) -> str:
    if not os.path.isabs(value):
        return value
    norm = os.path.normpath(value)
    for base in (folder, staging):
        if base and _below(norm, base):
            return os.path.relpath(norm, base)
    if tree_root and _below(norm, tree_root):
        return os.path.relpath(norm, folder)
    return value


def record_paths(obj: Any, folder: str | Path, *, staging: str | Path | None = None,
                 tree_root: str | Path | None = None) -> Any:
    """``obj`` (a string, or lists and dicts of them) with its absolute paths as a run folder records them.

    A path inside the run ``folder`` (or inside ``staging``, the hidden folder it is written in) becomes
    relative to it; a path below ``tree_root`` (a folder holding both the run folder and inputs, moved as a
    whole) becomes ``os.path.relpath`` from ``folder``; any other path, and every relative string, stays as
    it is. A comma-separated list of paths (SUMO's ``--additional-files a,b``) is treated item by item.
    ``folder``, ``staging`` and ``tree_root`` are absolute, resolved paths.
    """
    args = (os.path.normpath(str(folder)), os.path.normpath(str(staging)) if staging else None,
            os.path.normpath(str(tree_root)) if tree_root else None)
    return _walk(obj, args)


def record_metrics(metrics: dict[str, Any], folder: str | Path, *, staging: str | Path | None = None,
                   tree_root: str | Path | None = None) -> dict[str, Any]:
    """``metrics.json`` with its paths recorded by :func:`record_paths`, every field but ``command`` (the
    user's command line, recorded as typed)."""
    return {k: v if k == "command" else record_paths(v, folder, staging=staging, tree_root=tree_root)
            for k, v in metrics.items()}


def _walk(obj: Any, args: tuple[str, str | None, str | None]) -> Any:
    if isinstance(obj, str):
        if "," in obj:
            return ",".join(_record_one(part, *args) for part in obj.split(","))
        return _record_one(obj, *args)
    if isinstance(obj, (list, tuple)):
        return [_walk(v, args) for v in obj]
    if isinstance(obj, dict):
        return {k: _walk(v, args) for k, v in obj.items()}
    return obj


def resolve_recorded(folder: str | Path, value: str | Path) -> Path:
    """The file a recorded path names: an absolute one as it is, a relative one joined to the run ``folder``
    (normalised, so ``..`` steps out of the folder)."""
    path = Path(value).expanduser()
    if path.is_absolute():
        return path
    return Path(os.path.normpath(Path(folder) / path))
