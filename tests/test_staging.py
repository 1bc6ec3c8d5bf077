"""controller.staging: output folders appear whole or not at all (pure file logic)."""

from __future__ import annotations

import os

import pytest

from controller import staging
from controller.staging import PARTIAL_NAME, partial_sibling, swap_into_place


def test_partial_sibling_is_hidden_next_to_the_target_and_carries_the_pid(tmp_path):
    final = tmp_path / "deep" / "out"
    tmp = partial_sibling(final)
    assert tmp.is_dir() and tmp.parent == final.parent and not final.exists()
    m = PARTIAL_NAME.match(tmp.name)
    assert m is not None and int(m.group(1)) == os.getpid() and tmp.name.startswith(".out.")
    assert partial_sibling(final) != tmp         # two writers never share a work folder


def test_swap_into_place_replaces_the_old_folder_and_deletes_it(tmp_path):
    final = tmp_path / "s"
    final.mkdir()
    (final / "a.csv").write_text("old\n")
    tmp = partial_sibling(final)
    (tmp / "a.csv").write_text("new\n")
    swap_into_place(tmp, final)
    assert (final / "a.csv").read_text() == "new\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]       # no .old-*, no .partial-*
    fresh = tmp_path / "t"
    tmp = partial_sibling(fresh)
    swap_into_place(tmp, fresh)
    assert fresh.is_dir() and sorted(p.name for p in tmp_path.iterdir()) == ["s", "t"]


def test_a_failed_rename_puts_the_old_folder_back(tmp_path, monkeypatch):
    final = tmp_path / "s"
    final.mkdir()
    (final / "a.csv").write_text("old\n")
    tmp = partial_sibling(final)
    (tmp / "a.csv").write_text("new\n")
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
