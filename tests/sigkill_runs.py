"""Run ``gafdata`` commands in child processes, some of them killed with a real SIGKILL part-way through.

``python tests/sigkill_runs.py PLAN.json`` imports LeRobot once, then forks one child per step of the
plan, so that each killed run and each resume is a separate process (as after ``kill -9``) without
paying LeRobot's import time again. A step is ``{"argv": [...], "kill": KILL or null}``; ``KILL`` is
``{"at": "add_frame" | "save_episode" | "finalize", "call": N, "after": bool}``: the child sends itself
SIGKILL at the N-th call (1-based) of ``FramePairWriter.add_frame`` / ``FramePairWriter.save_episode`` /
LeRobot's ``finalize``, before it runs or just after it returned.

The network is disabled in every child: each attempt to open an IP connection is refused and recorded
in ``PLAN["connections"]`` (a file the test reads). The last stdout line is a JSON list with, per
step, its exit code (``rc``, negative: killed by that signal) and what it left in the partial folder of
its ``--out`` (``partial``: ``None`` when there is none, else its ``total_episodes`` in
``meta/info.json``, the number of ``completed`` sources in gaf's progress file and whether
``meta/episodes`` exists).

:func:`run_plan` runs a plan from a test, with ``HF_HUB_OFFLINE=1`` and ``HF_ENDPOINT`` pointing at a
port nobody listens on.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent

#: An endpoint that cannot answer (port 9, "discard", is closed on the test machines; the guard refuses
#: the connection before it is tried anyway).
DEAD_ENDPOINT = "http://127.0.0.1:9"


def kill_at(at: str, call: int, after: bool = False) -> dict[str, Any]:
    """A plan step's ``kill``: SIGKILL at the ``call``-th ``at`` (see the module docstring)."""
    return {"at": at, "call": int(call), "after": bool(after)}


def run_plan(
    tmp: Path, steps: Sequence[tuple[Sequence[str], dict[str, Any] | None]], timeout: float = 300
) -> tuple[list[dict[str, Any]], list[str], str]:
    """Run ``steps`` (``(argv, kill)`` pairs) in order; returns each step's result (its ``rc`` and
    ``partial``, see the module docstring), the network connections the children tried, and the
    children's stderr."""
    connections = tmp / "connections.log"
    plan = {
        "steps": [{"argv": [str(a) for a in argv], "kill": kill} for argv, kill in steps],
        "connections": str(connections),
    }
    plan_file = tmp / "plan.json"
    plan_file.write_text(json.dumps(plan))
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_ENDPOINT": DEAD_ENDPOINT, "OMP_NUM_THREADS": "1"}
    env["HF_LEROBOT_HOME"] = str(tmp / "lerobot_home")
    env.pop("HF_TOKEN", None)
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), str(plan_file)],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    codes = json.loads(proc.stdout.strip().splitlines()[-1])
    tried = connections.read_text().splitlines() if connections.exists() else []
    return codes, tried, proc.stderr


def _disable_network(log_path: str) -> None:
    """Refuse (and record) every IP connection this process tries to open."""
    real_connect = socket.socket.connect
    real_connect_ex = socket.socket.connect_ex

    def refuse(sock: socket.socket, address: Any) -> None:
        if sock.family in (socket.AF_INET, socket.AF_INET6):
            with open(log_path, "a") as f:
                f.write(f"{address}\n")
            raise OSError(101, "Network is unreachable (disabled by the SIGKILL test)")

    def connect(sock: socket.socket, address: Any) -> None:
        refuse(sock, address)
        return real_connect(sock, address)

    def connect_ex(sock: socket.socket, address: Any) -> int:
        refuse(sock, address)
        return real_connect_ex(sock, address)

    socket.socket.connect = connect  # type: ignore[method-assign]
    socket.socket.connect_ex = connect_ex  # type: ignore[method-assign]


def _install_kill(kill: dict[str, Any]) -> None:
    """Make this process SIGKILL itself at the point ``kill`` names."""
    from gafdata.video import dataset_class
    from gafdata.writer import FramePairWriter

    owner = dataset_class() if kill["at"] == "finalize" else FramePairWriter
    original = getattr(owner, kill["at"])
    calls = [0]

    def wrapped(self: Any, *a: Any, **k: Any) -> Any:
        calls[0] += 1
        hit = calls[0] == kill["call"]
        if hit and not kill["after"]:
            os.kill(os.getpid(), signal.SIGKILL)
        result = original(self, *a, **k)
        if hit:
            os.kill(os.getpid(), signal.SIGKILL)
        return result

    setattr(owner, kill["at"], wrapped)


def _child(step: dict[str, Any], connections: str) -> int:
    _disable_network(connections)
    if step["kill"]:
        _install_kill(step["kill"])
    from gaf.cli import main

    return main(step["argv"])


def _partial_state(out: Path) -> dict[str, Any] | None:
    """What a step left in ``out``'s partial folder (``None``: no partial)."""
    from gafdata.writer import PROGRESS_FILE, partial_path

    partial = partial_path(out)
    if not partial.is_dir():
        return None
    state: dict[str, Any] = {"episodes_meta": (partial / "meta" / "episodes").is_dir()}
    for name, key, path in (
        ("total_episodes", "total_episodes", "meta/info.json"),
        ("completed", "completed_sources", PROGRESS_FILE),
    ):
        try:
            value = json.loads((partial / path).read_text())[key]
        except (OSError, ValueError, KeyError):
            value = None
        state[name] = len(value) if isinstance(value, list) else value
    return state


def main(plan_file: str) -> int:
    plan = json.loads(Path(plan_file).read_text())
    sys.path.insert(0, str(REPO))
    from gafdata.video import dataset_class

    dataset_class()  # LeRobot (and torch) once, before any fork
    import gaf.cli  # noqa: F401

    codes: list[int] = []
    for step in plan["steps"]:
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            rc = 3
            try:
                rc = _child(step, plan["connections"])
            except SystemExit as e:
                rc = e.code if isinstance(e.code, int) else 1
            except BaseException:
                import traceback

                traceback.print_exc()
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(rc)
        _, status = os.waitpid(pid, 0)
        out = Path(step["argv"][step["argv"].index("--out") + 1]) if "--out" in step["argv"] else None
        codes.append({"rc": os.waitstatus_to_exitcode(status), "partial": _partial_state(out) if out else None})
    print(json.dumps(codes))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
