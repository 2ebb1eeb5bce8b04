"""scripts/eval_rollouts.py without rolling out: arms given as finished ``lerobot-eval`` outputs are read,
rated with Wilson intervals and compared with McNemar's test on the paired seeds."""

from __future__ import annotations

import argparse
import json
import runpy
from pathlib import Path
from types import SimpleNamespace

import pytest

#: The script's functions, run by runpy (scripts are not a package).
eval_rollouts = SimpleNamespace(
    **runpy.run_path(str(Path(__file__).resolve().parents[1] / "scripts" / "eval_rollouts.py"))
)


def _finished(out: Path, name: str, successes: list[bool]) -> None:
    d = out / name
    d.mkdir(parents=True)
    per_task = [{"task": "push_button", "metrics": {"successes": successes}}]
    info = {"overall": {"pc_success": 100.0 * sum(successes) / len(successes)}, "per_task": per_task}
    (d / "eval_info.json").write_text(json.dumps(info))


def test_paired_report_of_finished_arms(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    out = tmp_path / "out"
    a = [True] * 8 + [False] * 2
    b = [True] * 3 + [False] * 7
    _finished(out, "gaf", a)
    _finished(out, "init_action", b)
    rep = eval_rollouts.main(["--arm", f"gaf={ckpt}", "--arm", f"init_action={ckpt}", "--seeds", "10",
                              "--references", "", "--out", str(out)])  # fmt: skip
    c = rep["comparisons"]["gaf vs init_action"]
    assert (c["n_paired"], c["a_only"], c["b_only"]) == (10, 5, 0)
    assert c["p_mcnemar"] == pytest.approx(2 / 2**5)
    text = capsys.readouterr().out
    assert (
        "8/10 (80 %, 95 % CI 49–94)" in text and json.loads((out / "rollouts.json").read_text())["seeds"][0] == 200000
    )


def test_arms_are_checked_before_anything_runs(tmp_path: Path) -> None:
    with pytest.raises(SystemExit):
        eval_rollouts.main(["--arm", f"gaf={tmp_path / 'missing'}", "--out", str(tmp_path / "o")])
    with pytest.raises(argparse.ArgumentTypeError, match="name=checkpoint"):
        eval_rollouts.parse_arm("gaf")


def test_an_unknown_reference_is_refused_before_any_arm_runs(tmp_path: Path) -> None:
    """``--references "''"`` (a shell's quotes kept inside a variable) once ran every arm, then raised a
    traceback at the references; it is now one line, before anything runs."""
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    out = tmp_path / "out"
    with pytest.raises(SystemExit, match=r"--references .*unknown"):
        eval_rollouts.main(["--arm", f"gaf={ckpt}", "--seeds", "3", "--references", "''", "--out", str(out)])
    assert not (out / "gaf").exists()
