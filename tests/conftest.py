"""Suite-wide guard: a skipped test is a test that did not run, so skips are counted.

A skip for a reason in `BY_DESIGN` is part of the suite's design (a parametrization that
does not apply, a GPU-only path on a CPU machine). Any other skip (a missing extra, no
offscreen GL) means this machine could not run part of the suite: the session fails and
lists them, unless ``VLASH_ALLOW_SKIPS=1`` says that is expected here. ``./test.sh`` sets
up every extra the suite needs, so on a machine like CI's nothing else is skipped.
"""

from __future__ import annotations

import os

import pytest

BY_DESIGN = (
    "pi0.5 only",
    "the CPU path: a machine without CUDA",
    "rerun is installed",
)
"""Skip reasons (prefixes) that are not a machine's shortcoming."""

_unplanned: list[tuple[str, str]] = []


def _reason(report: pytest.TestReport) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        return str(longrepr[2]).removeprefix("Skipped: ")
    return str(longrepr)


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.skipped and not hasattr(report, "wasxfail"):
        reason = _reason(report)
        if not reason.startswith(BY_DESIGN):
            _unplanned.append((report.nodeid, reason))


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if not _unplanned or os.environ.get("VLASH_ALLOW_SKIPS") == "1":
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    lines = [f"{len(_unplanned)} tests skipped for reasons of this machine (not by design):"]
    lines += [f"  {nodeid}: {reason}" for nodeid, reason in _unplanned]
    lines.append(
        "install what they need (./test.sh sets up every extra), or set VLASH_ALLOW_SKIPS=1"
    )
    if reporter is not None:
        reporter.write_line("")
        reporter.write_line("\n".join(lines), red=True)
    if session.exitstatus == 0:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
