"""Staged outputs: temporaries named for their writer, removed only when it is gone;
exclusive publication."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from spikefuse.events.staging import host_tag, publish, remove_stale_temps, temp_name


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_temp_name_is_beside_hidden_and_names_this_process(tmp_path):
    tmp = temp_name(tmp_path / "run.h5")
    assert tmp.parent == tmp_path and tmp.suffix == ".h5"
    assert tmp.name.startswith(f".run.h5.tmp-{host_tag()}-{os.getpid()}-")
    assert temp_name(tmp_path / "run.h5") != tmp
    assert temp_name(tmp_path / "v.mp4", ".tmp.mp4").name.endswith(".tmp.mp4")


def test_only_dead_writers_temporaries_of_this_output_are_removed(tmp_path):
    dead, host = _dead_pid(), host_tag()
    stale_file = tmp_path / f".run.h5.tmp-{host}-{dead}-deadbeef.h5"
    stale_dir = tmp_path / f".run.h5.tmp-{host}-{dead}-cafef00d"
    stale_dir.mkdir()
    (stale_dir / "part").write_text("x")
    keep = [tmp_path / f".run.h5.tmp-{host}-{os.getpid()}-deadbeef.h5",  # a live process's
            tmp_path / f".run.h5.tmp-other_host-{dead}-deadbeef.h5",  # another machine's
            tmp_path / f".run.h5.tmp-{host}-{dead}-nothex00.h5",  # not the pattern
            tmp_path / ".run.h5.tmp-backup.h5",  # a user's file
            tmp_path / f".run2.h5.tmp-{host}-{dead}-deadbeef.h5",  # another output's
            tmp_path / "run.h5"]
    stale_file.write_text("x")
    for p in keep:
        p.write_text("x")
    assert sorted(remove_stale_temps(tmp_path / "run.h5")) == sorted([stale_file, stale_dir])
    assert all(p.exists() for p in keep) and not stale_file.exists() and not stale_dir.exists()


def test_publish_is_exclusive_without_overwrite(tmp_path):
    final = tmp_path / "out.csv"
    tmp = tmp_path / ".out.csv.tmp-1-00000000.csv"
    tmp.write_text("first")
    publish(tmp, final, overwrite=False)
    assert final.read_text() == "first" and not tmp.exists()
    tmp.write_text("second")
    with pytest.raises(ValueError, match="created by another run while this one was writing"):
        publish(tmp, final, overwrite=False)
    assert final.read_text() == "first" and not tmp.exists()
    tmp.write_text("third")
    publish(tmp, final, overwrite=True)
    assert final.read_text() == "third" and not tmp.exists()
