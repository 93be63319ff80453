"""The test suite's cost per test in CPU seconds (the test's process and the processes it started), which
load on the machine changes far less than wall time. A pytest plugin, then a table of the slowest:

    rm -f /tmp/cpu.*.jsonl; PYTHONPATH=benchmarks CPUTIME_OUT=/tmp/cpu python -m pytest -q -p pytest_cputime
    python benchmarks/pytest_cputime.py /tmp/cpu 15

Setup and teardown (module fixtures: the shared compiles) count toward the test that ran them.
"""

import glob
import json
import os
import resource
import sys
import time

import pytest


def _cpu() -> float:
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    c0, w0 = _cpu(), time.perf_counter()
    yield
    row = (item.nodeid, _cpu() - c0, time.perf_counter() - w0)
    out = os.environ.get("CPUTIME_OUT")
    if out:  # one line per test, written at once: a suite cut short still leaves its table
        with open(f"{out}.{os.environ.get('PYTEST_XDIST_WORKER', 'main')}.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")


def main(prefix: str, n: int = 15) -> None:
    rows = [json.loads(line) for path in glob.glob(f"{prefix}.*.jsonl") for line in open(path)]
    total = sum(r[1] for r in rows)
    print(f"{len(rows)} tests, {total / 60:.1f} CPU-min in all; the {n} costliest:")
    print(f"{'CPU s':>7} {'wall s':>7}  test")
    for nodeid, cpu, wall in sorted(rows, key=lambda r: -r[1])[:n]:
        print(f"{cpu:7.1f} {wall:7.1f}  {nodeid}")


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 15)
