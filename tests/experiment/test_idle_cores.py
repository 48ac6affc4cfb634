"""cores.idle_cores: the worker processes of generate's designs and experiment runs are started
on idle cores only (on a shared machine more processes of one session get no more CPU)."""

import pytest

from generator import cores


@pytest.mark.parametrize("n_cores, load, expected", [
    (2, 0.2, 2), (2, 1.0, 2), (2, 1.4, 2), (2, 1.6, 1), (2, 3.7, 1), (2, 12.0, 1),
    (4, 2.0, 3), (4, 0.0, 4), (1, 0.0, 1)])
def test_idle_cores_leave_out_the_busy_ones(monkeypatch, n_cores, load, expected):
    monkeypatch.setattr(cores.os, "sched_getaffinity", lambda _pid: set(range(n_cores)))
    monkeypatch.setattr(cores.os, "getloadavg", lambda: (load, load, load))
    assert cores.available_cores() == n_cores
    assert cores.idle_cores() == expected


def test_without_a_load_average_every_core_counts(monkeypatch):
    def unavailable():
        raise OSError("no load average")
    monkeypatch.setattr(cores.os, "sched_getaffinity", lambda _pid: {0, 1})
    monkeypatch.setattr(cores.os, "getloadavg", unavailable)
    assert cores.idle_cores() == 2
