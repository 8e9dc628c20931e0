"""The flight progress a UAV process leaves for its launcher (``--progress-file``), and
the launcher's reading of it (`cloudwing fleet`'s progress line: its UAV processes run
--quiet)."""

from __future__ import annotations

import types

from cloudwing.common import progress
from cloudwing.common.progress import ProgressFile, read_progress
from cloudwing.deploy.launch.fleet import _flown


def test_the_file_changes_at_most_once_a_period_and_close_writes_the_last(tmp_path,
                                                                          monkeypatch):
    now = [10_000_000_000]
    monkeypatch.setattr(progress.time, "monotonic_ns", lambda: now[0])
    f = tmp_path / "uav.progress"
    p = ProgressFile(f, every_s=1.0)
    p.update(0.02)
    assert read_progress(f) == 0.02             # the first tick is written at once
    now[0] += 500_000_000
    p.update(0.5)
    assert read_progress(f) == 0.02             # not half a second later
    now[0] += 600_000_000
    p.update(1.1)
    assert read_progress(f) == 1.1
    p.close(30.0)
    assert read_progress(f) == 30.0
    assert sorted(x.name for x in tmp_path.iterdir()) == ["uav.progress"]   # no .tmp left


def test_no_file_garbage_and_no_path_read_as_not_known(tmp_path):
    assert read_progress(tmp_path / "missing") is None
    (tmp_path / "bad").write_text("half a numb")
    assert read_progress(tmp_path / "bad") is None
    ProgressFile(None).update(1.0)               # does nothing, raises nothing
    gone = ProgressFile(tmp_path / "nodir" / "uav.progress")
    gone.update(1.0)                             # a directory that is not there: no fault
    gone.close(2.0)
    assert gone.path is None


def test_the_fleet_line_shows_the_slowest_process_once_every_one_has_said(tmp_path):
    def node(name: str) -> object:
        return types.SimpleNamespace(log=tmp_path / f"{name}.log")
    uavs = {"uavs1": node("uavs1"), "uavs2": node("uavs2")}
    assert _flown(uavs) is None
    (tmp_path / "uavs1.progress").write_text("12.5\n")
    assert _flown(uavs) is None                  # uavs2 has not said yet
    (tmp_path / "uavs2.progress").write_text("7.25\n")
    assert _flown(uavs) == 7.25
