"""Suite-wide: the skip list. Every skipped test (and skipped module) is printed at the end of the run,
and with ``DOORKIT_SKIPS_OUT=FILE`` its node ids are written there, one a line, for `.ci/run` to
compare with `.ci/expected_skips.txt` (a skip that is not on that list, or a listed one that ran,
fails CI: a broken import or a refusing planner must not pass as "skipped")."""

from __future__ import annotations

import os
from pathlib import Path

_SKIPPED: dict[str, str] = {}  # node id -> reason
_FUZZ_SEEDS: dict[str, int] = {}  # node id -> the seed its fuzz run drew (test_api_fuzz.py)


def _reason(report) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:  # (path, line, "Skipped: reason")
        return str(longrepr[2]).removeprefix("Skipped: ")
    return str(longrepr)


def pytest_runtest_logreport(report):
    if report.skipped and not hasattr(report, "wasxfail"):
        _SKIPPED.setdefault(report.nodeid, _reason(report))
    for name, value in report.user_properties:
        if name == "fuzz_seed":
            _FUZZ_SEEDS[report.nodeid] = value


def pytest_collectreport(report):
    if report.skipped:
        _SKIPPED.setdefault(report.nodeid, _reason(report))


def pytest_terminal_summary(terminalreporter):
    if _FUZZ_SEEDS:
        terminalreporter.section("fuzz seeds (replay one with DOORKIT_FUZZ_SEED=S)")
        for nodeid, value in sorted(_FUZZ_SEEDS.items()):
            terminalreporter.write_line(f"{nodeid}  seed {value}")
    terminalreporter.section(f"skipped tests: {len(_SKIPPED)}")
    for nodeid, reason in sorted(_SKIPPED.items()):
        terminalreporter.write_line(f"{nodeid}  # {reason}")
    out = os.environ.get("DOORKIT_SKIPS_OUT")
    if out:
        Path(out).write_text("".join(f"{nodeid}\n" for nodeid in sorted(_SKIPPED)))


def pytest_addoption(parser):
    # test_api_fuzz.py's budget and seed (also DOORKIT_FUZZ_CASES / DOORKIT_FUZZ_SEED); here, at the root,
    # so the options parse whichever test paths are on the command line
    parser.addoption("--fuzz-cases", type=int, default=None,
                     help="schemathesis cases per API operation and generation mode (make test: 10, make fuzz: 1000)")
    parser.addoption("--fuzz-seed", type=int, default=None,
                     help="the fuzz run's seed (default: a fresh one each run, printed; pin it to reproduce)")
