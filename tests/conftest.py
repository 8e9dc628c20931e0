"""Shared fixtures: the packaged airframe, its trim and linearisation (computed once)."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

import pytest

from cloudwing.common.airframe import Airframe, load_airframe
from cloudwing.common.linearisation import LinearModel, linearise
from cloudwing.common.trim import Trim, solve_trim


def pytest_configure(config: pytest.Config) -> None:
    """The numba kernels compiled once, before any test worker starts: a bare ``pytest -n
    2`` on a cold cache had every worker (and the nodes of their first tests) compile the
    same kernels at once.  ``make test`` has done it already (``cloudwing warm``), and a
    warm cache costs only the check."""
    opt = config.option
    if hasattr(config, "workerinput") or any(   # a worker (its controller did it), or no run
            getattr(opt, o, False) for o in ("collectonly", "help", "markers", "fixtures",
                                             "version", "showfixtures")):
        return
    from cloudwing.deploy.warm import ensure_warm

    capman = config.pluginmanager.getplugin("capturemanager")

    def say(msg: str) -> None:
        with capman.global_and_fixture_disabled() if capman else contextlib.nullcontext():
            print(f"[tests] {msg}", file=sys.stderr, flush=True)
    try:
        ensure_warm(say)
    except KeyboardInterrupt:
        pytest.exit("interrupted during the numba warm-up", returncode=2)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The modules with the most ``slow`` tests first, each module's tests in their order
    (its module fixtures are made once a worker).  ``make test``'s xdist (``--dist
    worksteal``) gives each worker a share of this order and lets an idle one take tests
    from the end of a busy one's, so the workers end on short tests together instead of
    one flying a 40 s stack alone."""
    slow: dict[str, int] = {}
    def module(it: pytest.Item) -> str:
        return getattr(getattr(it, "module", None), "__name__", "")
    for it in items:
        slow[module(it)] = slow.get(module(it), 0) + (it.get_closest_marker("slow") is not None)
    items.sort(key=lambda it: -slow[module(it)])


@pytest.fixture(scope="session")
def airframe() -> Airframe:
    return load_airframe()


@pytest.fixture(scope="session")
def trim(airframe: Airframe) -> Trim:
    return solve_trim(airframe, airspeed_m_s=17.0, altitude_m=100.0, gamma_rad=0.0)


@pytest.fixture(scope="session")
def models(airframe: Airframe, trim: Trim) -> tuple[LinearModel, LinearModel]:
    return linearise(airframe, trim, Ts_s=0.02, altitude_form="paper")


RT_NICE = -10    # a real-time flight's nodes against the other workers' tests: ~9:1 weight


@pytest.fixture(autouse=True)
def _realtime_before_the_rest(request: pytest.FixtureRequest) -> Iterator[None]:
    """A ``realtime`` test's nodes (children of this worker's thread, which they inherit
    its nice value from) take the CPU before the other workers' lockstep and in-process
    tests: their checks depend on meeting the clock, the others' only on finishing.  On a
    CI run a real-time failover once saw 62 of its last 100 control packets late while
    the other worker flew (two workers then).  Without CAP_SYS_NICE nothing changes."""
    before = os.getpriority(os.PRIO_PROCESS, 0)
    raised = False
    if request.node.get_closest_marker("realtime") is not None:
        with contextlib.suppress(PermissionError):
            os.setpriority(os.PRIO_PROCESS, 0, before + RT_NICE)
            raised = True
    try:
        yield
    finally:
        if raised:
            os.setpriority(os.PRIO_PROCESS, 0, before)
