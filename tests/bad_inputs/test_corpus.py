"""Every case of the bad-input corpus (``bad_input_cases.CASES``) exits 1 with one line that names the input:
no internal error, no traceback, no input changed or deleted, no partial output published as a valid
dataset, bounded time, and for the JPEG bomb bounded memory."""

from __future__ import annotations

import contextlib
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from bad_input_cases import CASES, Case, Run, Sources
from gaf_testing import REPO

from gaf.cli import main

#: A child that runs the CLI and reports its own peak RSS (VmHWM: ``ru_maxrss`` of a child would carry
#: the forking pytest's peak across exec).
CHILD = (
    "import sys\n"
    "from gaf.cli import main\n"
    "rc = main(sys.argv[1:])\n"
    "hwm = [ln for ln in open('/proc/self/status') if ln.startswith('VmHWM:')][0].split()[1]\n"
    "print('peak_rss_kb', hwm, file=sys.stderr)\n"
    "sys.exit(rc)\n"
)


@pytest.fixture(scope="session")
def sources(tmp_path_factory) -> Sources:
    return Sources(tmp_path_factory.mktemp("bad_input_sources"))


def _tree(root: Path) -> dict[str, bytes]:
    if root.is_file():
        return {root.name: root.read_bytes()}
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _run(run: Run, capsys) -> tuple[int, str]:
    if not run.subprocess:
        rc = main(run.argv)
        return rc, capsys.readouterr().err
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", CHILD, *run.argv], capture_output=True, text=True, timeout=120,
                          env=env, cwd=REPO)  # fmt: skip
    lines = proc.stderr.strip().splitlines()
    assert lines and lines[-1].startswith("peak_rss_kb"), proc.stderr
    peak_gib = int(lines[-1].split()[1]) / 2**20
    assert run.max_rss_gib is None or peak_gib < run.max_rss_gib, f"peak RSS {peak_gib:.2f} GiB"
    return proc.returncode, "\n".join(lines[:-1])


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, sources: Sources, tmp_path: Path, monkeypatch, capsys):
    run = case.make(sources, tmp_path)
    capsys.readouterr()  # what building the inputs printed
    before = {p: _tree(p) for p in run.inputs}
    # main() sets up logging on the stderr of its first call; each case gets a handler on its own.
    monkeypatch.setattr(logging.getLogger(), "handlers", [])
    # Libraries' own handlers may hold the stderr of an earlier case (closed): drop such records quietly.
    monkeypatch.setattr(logging, "raiseExceptions", False)
    with contextlib.ExitStack() as stack:
        if run.context:
            stack.enter_context(run.context(monkeypatch))
        endpoint = os.environ.get("HF_ENDPOINT", "")
        t0 = time.monotonic()
        rc, err = _run(run, capsys)
        elapsed = time.monotonic() - t0
    assert "Traceback" not in err and "internal error" not in err, err
    assert rc == 1, err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("gafdata: ")]  # not log records
    command = run.argv[0]
    last = lines[-1]
    if command == "validate" and not last.startswith("gafdata validate: error:"):
        assert all(ln.startswith(f"{run.argv[1]}: ") for ln in lines), err  # one line per problem
    else:
        assert last.startswith(f"gafdata {command}: error:"), err
    for name in run.names:
        assert name in last, f"{name!r} not named in: {last}"
    if case.klass == "hub" and "offline" not in case.id:
        assert endpoint and endpoint.split("//")[-1] in last, last  # which Hub was asked
    if run.max_seconds is not None:
        assert elapsed < run.max_seconds, f"took {elapsed:.1f} s"
    for path, tree in before.items():
        assert path.exists() and _tree(path) == tree, f"{path} was changed"
    for path in run.absent:
        assert not path.exists(), f"{path} was left behind"
    if run.out is not None and run.out.exists() and command != "validate":
        from gafdata.errors import GafDataError
        from gafdata.validate import validate_dataset

        with contextlib.suppress(GafDataError):  # no dataset at all
            assert validate_dataset(run.out) != [], f"{run.out} was published as a valid dataset"
