"""controller.runs.staging: output folders appear whole or not at all (pure file logic)."""

from __future__ import annotations

import os
import signal

import pytest

from controller.runs import staging
from controller.runs.staging import PARTIAL_NAME, partial_sibling, swap_into_place, this_host


def test_partial_sibling_is_hidden_next_to_the_target_and_carries_the_pid(tmp_path):
    final = tmp_path / "deep" / "out"
    tmp = partial_sibling(final)
    assert tmp.is_dir() and tmp.parent == final.parent and not final.exists()
    m = PARTIAL_NAME.match(tmp.name)
    assert m is not None and tmp.name.startswith(".out.")
    assert m.group(1) == this_host() and int(m.group(2)) == os.getpid()
    assert partial_sibling(final) != tmp         # two writers never share a work folder


def _old_and_new(tmp_path):
    """A previous folder ``s`` (a.csv = old) and a new one in its work folder (a.csv = new)."""
    final = tmp_path / "s"
    final.mkdir()
    (final / "a.csv").write_text("old\n")
    tmp = partial_sibling(final)
    (tmp / "a.csv").write_text("new\n")
    return final, tmp


def test_swap_into_place_replaces_the_old_folder_and_deletes_it(tmp_path):
    final, tmp = _old_and_new(tmp_path)
    swap_into_place(tmp, final)
    assert (final / "a.csv").read_text() == "new\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]       # no .old-*, no .partial-*
    fresh = tmp_path / "t"
    tmp = partial_sibling(fresh)
    swap_into_place(tmp, fresh)
    assert fresh.is_dir() and sorted(p.name for p in tmp_path.iterdir()) == ["s", "t"]


def test_a_failed_rename_puts_the_old_folder_back(tmp_path, monkeypatch):
    final, tmp = _old_and_new(tmp_path)
    real = os.replace
    calls = []

    def flaky(src, dst):            # the second rename (new into place) fails: disk full
        calls.append((src, dst))
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real(src, dst)
    monkeypatch.setattr(staging.os, "replace", flaky)
    with pytest.raises(OSError):
        swap_into_place(tmp, final)
    assert (final / "a.csv").read_text() == "old\n" and (tmp / "a.csv").read_text() == "new\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([tmp.name, "s"])


def test_a_ctrl_c_between_the_renames_waits_until_both_are_done(tmp_path, monkeypatch):
    final, tmp = _old_and_new(tmp_path)
    real = os.replace
    calls = []

    def interrupted_after_the_first(src, dst):   # Ctrl-C lands right after the old one moved
        calls.append(src)
        real(src, dst)
        if len(calls) == 1:
            os.kill(os.getpid(), signal.SIGINT)
    monkeypatch.setattr(staging.os, "replace", interrupted_after_the_first)
    with pytest.raises(KeyboardInterrupt):
        swap_into_place(tmp, final)
    # the interrupt came, but only after the swap: new in place, nothing stranded under .old-*
    assert len(calls) == 2 and (final / "a.csv").read_text() == "new\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
