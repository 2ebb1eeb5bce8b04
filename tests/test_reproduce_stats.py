"""scripts/reproduce.py without training: its statistics, the command lines it builds, and the report.

The statistics are checked against values computed by hand (and published in textbooks): Wilson
intervals, McNemar's exact test, Fisher's exact test (the tea-tasting table). The command-line tests
run ``Runner.per_task`` with a ``sh`` that records each command and writes the file the real step
would (a checkpoint folder, an ``eval_info.json``), so they check what the script would execute.
"""

from __future__ import annotations

import json
import re
import runpy
from pathlib import Path

import pytest

from gaf import reproduction, rollouts, stats
from gaf.reproduction import Reproduction

REPO = Path(__file__).resolve().parents[1]
# The budgets and the report are the script's own (scripts/reproduce.py).
_script = runpy.run_path(str(REPO / "scripts" / "reproduce.py"), run_name="gaf_reproduce")
BUDGETS = _script["BUDGETS"]
write_report = _script["write_report"]


# ── statistics ───────────────────────────────────────────────────────────


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [(0, 10, 0.0, 0.2775), (5, 10, 0.2366, 0.7634), (10, 10, 0.7225, 1.0), (1, 40, 0.0044, 0.1288)],
)
def test_wilson_interval_known_values(k, n, lo, hi):
    got = stats.wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-4)


def test_wilson_interval_edges():
    assert stats.wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        stats.wilson_interval(3, 2)
    # Narrower with more trials at the same rate.
    w10 = stats.wilson_interval(5, 10)
    w40 = stats.wilson_interval(20, 40)
    assert w40[1] - w40[0] < w10[1] - w10[0]


def test_mcnemar_exact_known_values():
    # 1 vs 9 discordant pairs: 2 * (C(10,0) + C(10,1)) / 2^10.
    assert stats.mcnemar_exact(1, 9) == pytest.approx(22 / 1024)
    assert stats.mcnemar_exact(9, 1) == pytest.approx(22 / 1024)
    assert stats.mcnemar_exact(0, 5) == pytest.approx(2 / 32)
    assert stats.mcnemar_exact(3, 3) == 1.0
    assert stats.mcnemar_exact(0, 0) == 1.0
    # 0 vs 6: 2 / 64 = 0.03125, the smallest count that can reach p < 0.05.
    assert stats.mcnemar_exact(0, 6) == pytest.approx(0.03125)


def test_fisher_exact_known_values():
    # Fisher's tea-tasting table [[3, 1], [1, 3]]: two-sided p = 34 / 70.
    assert stats.fisher_exact(3, 4, 1, 4) == pytest.approx(34 / 70)
    # [[8, 2], [1, 5]]: tables at least as extreme, x in {0, 1, 8, 9}, sum to 0.0349650...
    assert stats.fisher_exact(8, 10, 1, 6) == pytest.approx(0.034965034965, rel=1e-9)
    assert stats.fisher_exact(0, 40, 0, 40) == 1.0
    assert stats.fisher_exact(10, 10, 0, 10) == pytest.approx(2 / 184756)


def test_paired_comparison_pairs_by_seed():
    a = {"successes": [True, True, False, True], "seeds": [1, 2, 3, 4]}
    b = {"successes": [False, True, True, False], "seeds": [4, 2, 3, 1]}
    t = stats.paired_comparison(a, b)
    # seed 1: a only, seed 2: both, seed 3: b? a False, b (seed 3) True -> b only; seed 4: a only.
    assert (t["n_paired"], t["a_only"], t["b_only"]) == (4, 2, 1)
    assert t["p_mcnemar"] == pytest.approx(stats.mcnemar_exact(2, 1))
    assert t["p_fisher"] == pytest.approx(stats.fisher_exact(3, 4, 2, 4))


def test_format_rate_shows_k_n_rate_and_interval():
    assert stats.format_rate({"successes": [True] * 5 + [False] * 5}) == "5/10 (50 %, 95 % CI 24–76)"
    assert stats.format_rate({"successes": [False] * 10}) == "0/10 (0 %, 95 % CI 0–28)"
    assert stats.format_rate(None) == "–"


# ── command lines ────────────────────────────────────────────────────────


def _flag(cmd: list[str], name: str) -> str | None:
    vals = [c.split("=", 1)[1] for c in cmd if c.startswith(f"--{name}=")]
    assert len(vals) <= 1, (name, vals)
    return vals[0] if vals else None


def _dry_runner(tmp_path: Path, budget: str, monkeypatch):
    """A Runner whose steps only record their command and leave the file the real step leaves."""
    runner = Reproduction(budget, BUDGETS[budget], tmp_path / budget, fresh=True, figdir=tmp_path / "fig")
    calls: list[tuple[str, list[str]]] = []

    def sh(name: str, cmd: list[str]) -> None:
        calls.append((name, cmd))
        out = Path(_flag(cmd, "output_dir") or tmp_path / "unused")
        if name.startswith("train_"):
            (out / "checkpoints" / "last" / "pretrained_model").mkdir(parents=True)
        elif name.startswith("fit_token_"):  # gaf.token_fit: the policy folder, then fit.json
            (Path(cmd[cmd.index("--into-policy") + 2])).mkdir(parents=True)
            after = {"held_out_mm": 3.0, "held_out_hold_mm": 100.0, "held_out_first_mm": 8.0,
                     "held_out_first_hold_mm": 200.0}  # fmt: skip
            Path(cmd[cmd.index("--json") + 1]).write_text(json.dumps({"after": after, "n_held_out": 7}))
        elif name.startswith("eval_"):
            # What lerobot-eval 0.6.1 writes: per-episode successes under per_task[i]["metrics"].
            n = int(_flag(cmd, "eval.n_episodes"))
            ok = [i % 3 == 0 for i in range(n)]
            out.mkdir(parents=True, exist_ok=True)
            info = {"per_task": [{"task_group": "gaf_pybullet", "task_id": 0, "metrics": {"successes": ok}}],
                    "overall": {"pc_success": 100.0 * sum(ok) / n, "n_episodes": n}}  # fmt: skip
            (out / "eval_info.json").write_text(json.dumps(info))
            seed0 = int(_flag(cmd, "seed"))
            clip = [{"task": "push_button", "seed": seed0 + i, "steps": 8, "clipped_steps": i % 2} for i in range(n)]
            (out / "clipped.jsonl").write_text("".join(json.dumps(r) + "\n" for r in clip))

    refs: list[tuple[str, str, range]] = []

    def reference(task, kind, seeds, episode_length, image_size):
        refs.append((task, kind, seeds))
        return {"pc_success": 0.0, "n_episodes": len(seeds), "successes": [False] * len(seeds),
                "seeds": list(seeds), "clipped_steps": [0] * len(seeds)}  # fmt: skip

    monkeypatch.setattr(runner, "sh", sh)
    monkeypatch.setattr(reproduction, "reference_rollouts", reference)
    return runner, calls, refs


@pytest.mark.parametrize("budget", ["smoke", "cpu", "gpu"])
def test_every_arm_trains_with_the_same_steps_rate_and_warmup_fraction(tmp_path, monkeypatch, budget):
    runner, calls, _ = _dry_runner(tmp_path, budget, monkeypatch)
    runner.per_task("push_button")
    trains = {name.removeprefix("train_push_button_"): cmd for name, cmd in calls if name.startswith("train_")}
    assert set(trains) == {"world_model", "gaf", "no_world_model", "diffusion"}
    acting = {k: trains[k] for k in ("gaf", "no_world_model", "diffusion")}
    steps = {k: int(_flag(c, "steps")) for k, c in acting.items()}
    warmup = {k: _flag(c, "policy.scheduler_warmup_steps") for k, c in acting.items()}
    lr = {k: _flag(c, "policy.optimizer_lr") for k, c in acting.items()}
    assert len(set(steps.values())) == 1, steps
    assert None not in warmup.values() and len(set(warmup.values())) == 1, warmup
    assert None not in lr.values() and len(set(lr.values())) == 1, lr
    assert _flag(acting["diffusion"], "policy.scheduler_name") == "cosine"
    b = BUDGETS[budget]
    for cmd in trains.values():  # the world model too: the same warm-up fraction of its own steps
        n, w = int(_flag(cmd, "steps")), int(_flag(cmd, "policy.scheduler_warmup_steps"))
        assert w == max(1, round(b.warmup_fraction * n)), cmd
        assert w < n or n <= 2, f"warm-up {w} never ends in {n} steps"


def test_cpu_budget_evaluates_every_arm_on_the_same_40_unseen_seeds(tmp_path, monkeypatch):
    runner, calls, refs = _dry_runner(tmp_path, "cpu", monkeypatch)
    res = runner.per_task("push_button")
    evals = {name: cmd for name, cmd in calls if name.startswith("eval_")}
    assert len(evals) == 4
    starts = {int(_flag(c, "seed")) for c in evals.values()}
    counts = {int(_flag(c, "eval.n_episodes")) for c in evals.values()}
    assert len(starts) == 1 and len(counts) == 1 and counts.pop() >= 40
    b = BUDGETS["cpu"]
    seeds = reproduction.eval_seed_range(b)
    assert seeds.start == starts.pop() and len(seeds) >= 40
    train_seeds = {int(c[c.index("--seed") + 1]) for n, c in calls if n.startswith("sim_train")}
    assert train_seeds == {rollouts.TRAIN_SEED0}
    assert not set(seeds) & set(range(rollouts.TRAIN_SEED0, rollouts.TRAIN_SEED0 + b.demos))
    assert {k for _, k, _ in refs} == {"hold_still", "random"} and all(s == seeds for *_, s in refs)
    for m in ("diffusion", "gaf_no_world_model", "gaf_init_action", "gaf", "hold_still", "random"):
        assert res[m]["seeds"] == list(seeds), m
    tests = res["tests"]
    assert set(tests) == {"diffusion", "gaf_no_world_model", "gaf_init_action", "hold_still", "random"}
    assert tests["hold_still"]["n_paired"] == len(seeds)
    # GAF's dry run succeeds on every third seed, hold_still on none: 14 discordant pairs for GAF.
    assert tests["hold_still"]["a_only"] == 14 and tests["hold_still"]["p_mcnemar"] == pytest.approx(2 / 2**14)


def test_cpu_budget_fits_the_wrist_token_and_acts_with_the_fitted_world_model(tmp_path, monkeypatch):
    runner, calls, _ = _dry_runner(tmp_path, "cpu", monkeypatch)
    runner.per_task("push_button")
    by_name = {name: cmd for name, cmd in calls}
    wm_ckpt = tmp_path / "cpu" / "train" / "push_button_world_model" / "checkpoints" / "last" / "pretrained_model"
    assert _flag(by_name["train_push_button_world_model"], "policy.gripper_token") == "images+state"
    fit = by_name["fit_token_push_button"]
    arg = {k: fit[fit.index(k) + 1] for k in ("--checkpoint", "--val-dataset", "--token-cameras", "--gripper-token",
                                              "--steps", "--val-episodes")}  # fmt: skip
    b = BUDGETS["cpu"]
    assert arg == {"--checkpoint": str(wm_ckpt), "--val-dataset": str(tmp_path / "cpu" / "data" / "push_button_test"),
                   "--token-cameras": "wrist", "--gripper-token": "images", "--steps": str(b.token_steps),
                   "--val-episodes": str(b.test_demos)}  # fmt: skip
    fitted = tmp_path / "cpu" / "token" / "push_button" / "world_model"
    assert _flag(by_name["train_push_button_gaf"], "policy.world_model_path") == str(fitted)
    assert _flag(by_name["eval_push_button_gaf_init_action"], "policy.path") == str(fitted)
    assert _flag(by_name["train_push_button_no_world_model"], "policy.world_model_path") is None
    # The fit runs once: a rerun finds its fit.json; its figures reach the report.
    assert runner.world_model("push_button", tmp_path / "cpu" / "data" / "push_button") == fitted
    assert [name for name, _ in calls].count("fit_token_push_button") == 1
    path = tmp_path / "results.md"
    write_report({"errors": {}, "seconds": 1.0}, runner, path, "python scripts/reproduce.py --budget cpu")
    assert "| push_button | 7 | 3.0 | 100.0 | 0.030 | 8.0 | 200.0 |" in path.read_text()


def test_a_budget_without_token_steps_acts_with_the_trained_world_model(tmp_path, monkeypatch):
    import dataclasses

    monkeypatch.setitem(BUDGETS, "cpu", dataclasses.replace(BUDGETS["cpu"], token_steps=0))
    runner, calls, _ = _dry_runner(tmp_path, "cpu", monkeypatch)
    runner.per_task("push_button")
    by_name = {name: cmd for name, cmd in calls}
    assert not any(name.startswith("fit_token") for name in by_name)
    assert _flag(by_name["train_push_button_world_model"], "policy.gripper_token") is None
    wm_ckpt = tmp_path / "cpu" / "train" / "push_button_world_model" / "checkpoints" / "last" / "pretrained_model"
    assert _flag(by_name["train_push_button_gaf"], "policy.world_model_path") == str(wm_ckpt)


def test_a_working_folder_of_another_budget_is_refused_in_one_line(tmp_path, monkeypatch, capsys):
    """Finished steps are reused by path: the old cpu budget's 8 demos at 64 px would have been trained on
    under the new sizes. A folder records its budget; another budget's run stops before any step."""
    import dataclasses

    out = tmp_path / "w"
    first = Reproduction("cpu", BUDGETS["cpu"], out, fresh=False, figdir=tmp_path / "fig")
    first.save()
    Reproduction("cpu", BUDGETS["cpu"], out, fresh=False, figdir=tmp_path / "fig")  # the same budget: fine
    monkeypatch.setitem(BUDGETS, "cpu", dataclasses.replace(BUDGETS["cpu"], demos=8, image_size=64))
    code = _script["main"](["--budget", "cpu", "--out", str(out), "--results", str(tmp_path / "r.md")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert str(out) in err and "demos, image_size" in err and "--fresh" in err
    assert not (tmp_path / "r.md").exists() and not (out / "demos").exists()
    # A folder from before budgets were recorded is refused too; --fresh starts over.
    legacy = tmp_path / "old"
    legacy.mkdir()
    (legacy / "results.json").write_text(json.dumps({"_commands": ["lerobot-train ..."]}))
    with pytest.raises(reproduction.GafDataError, match="another budget"):
        Reproduction("cpu", BUDGETS["cpu"], legacy, fresh=False, figdir=tmp_path / "fig")
    assert Reproduction("cpu", BUDGETS["cpu"], legacy, fresh=True, figdir=tmp_path / "fig").results["_budget"]


def test_eval_seeds_must_not_meet_demo_seeds():
    b = BUDGETS["cpu"]
    too_many = reproduction.Budget(**{**b.__dict__, "demos": rollouts.EVAL_SEED0 + 1})
    with pytest.raises(ValueError, match="demos' seeds"):
        reproduction.eval_seed_range(too_many)


def test_report_shows_rates_with_intervals_and_p_values(tmp_path, monkeypatch):
    runner, _calls, _refs = _dry_runner(tmp_path, "cpu", monkeypatch)
    cell = runner.per_task("push_button")
    report = {"errors": {}, "seconds": 60.0, "success": {"push_button": cell}}
    path = tmp_path / "results.md"
    write_report(report, runner, path, "python scripts/reproduce.py --budget cpu")
    text = path.read_text()
    assert re.search(r"at commit ([0-9a-f]{7,}(\+changes)?|unknown)\. Budget \*\*cpu\*\*", text), text[:400]
    assert "| GAF (full) | 14/40 (35 %, 95 % CI 22–50) |" in text
    assert "| reference: hold still (current EE pose) | 0/40 (0 %, 95 % CI 0–9) |" in text
    assert re.search(r"\| push_button \| reference: random .* \| 40 \| 14/0 \| 0\.000122 \| ", text), text
    assert "Episodes per cell: n = 40" in text
    # Clipped steps from the env's clip log: every odd seed of 40 had one, in each of 4 arms.
    assert cell["gaf"]["clipped_steps"] == [i % 2 for i in range(40)]
    assert "| GAF (full) | 20 | 20/40 |" in text
    assert (tmp_path / "results" / "success.png").is_file()


# ── the reference rows, through the real env ─────────────────────────────


def test_reference_rollouts_run_the_env_on_the_given_seeds():
    seeds = range(rollouts.EVAL_SEED0, rollouts.EVAL_SEED0 + 2)
    hold = rollouts.reference_rollouts("push_button", "hold_still", seeds, 4, 32)
    assert hold["n_episodes"] == 2 and hold["seeds"] == list(seeds)
    assert hold["successes"] == [False, False] and hold["clipped_steps"] == [0, 0]
    rnd = rollouts.reference_rollouts("push_button", "random", seeds, 4, 32)
    assert rnd["n_episodes"] == 2 and rnd["clipped_steps"] == [0, 0]  # drawn inside the box
    with pytest.raises(ValueError, match="hold_still or random"):
        rollouts.reference_rollouts("push_button", "expert", seeds, 4, 32)


@pytest.mark.slow
def test_evaluate_reads_what_lerobot_eval_writes(tmp_path):
    """``Runner.evaluate`` on a real ``lerobot-eval`` output (the scripted expert of test_env_gaf)."""
    import shutil

    import test_env_gaf  # registers --policy.type=gafexpert in this process

    seeds = range(rollouts.EVAL_SEED0, rollouts.EVAL_SEED0 + 2)
    test_env_gaf._lerobot_eval(tmp_path, "push_button", len(seeds), seeds.start)
    runner = Reproduction("smoke", BUDGETS["smoke"], tmp_path / "w", fresh=True, figdir=tmp_path / "fig")
    shutil.move(tmp_path / "eval_push_button", tmp_path / "w" / "eval" / "expert")
    res = runner.evaluate("expert", tmp_path / "unused", "push_button", seeds, [])
    assert res["successes"] == [True, True] and res["n_episodes"] == 2 and res["pc_success"] == 100.0
    assert res["seeds"] == list(seeds) and res["clipped_steps"] == [0, 0]
    assert stats.format_rate(res) == "2/2 (100 %, 95 % CI 34–100)"


def test_spatial_rolls_each_arm_out_at_every_grid_position(tmp_path, monkeypatch):
    """The smoke budget's 2x2 grid: one ``lerobot-eval`` per arm and position, each with its placement
    (the end-to-end smoke test runs a 1x1 grid), and the section's picture and lines in the report."""
    runner, calls, _ = _dry_runner(tmp_path, "smoke", monkeypatch)
    runner.per_task("push_button")  # the checkpoints the section rolls out
    calls.clear()
    sp = runner.spatial()
    evals = {name: cmd for name, cmd in calls if name.startswith("eval_spatial_push_button_")}
    assert len(evals) == len(calls) == 2 * 2 * 2
    for name, cmd in evals.items():
        arm = "diffusion" if "_diffusion_" in name else "gaf"
        assert _flag(cmd, "policy.path").endswith(f"push_button_{arm}/checkpoints/last/pretrained_model"), cmd
        assert _flag(cmd, "env.cameras") == ("inputs" if arm == "diffusion" else None), cmd
        assert int(_flag(cmd, "eval.n_episodes")) == 1
    placements = {_flag(cmd, "env.placement") for cmd in evals.values()}
    assert len(placements) == 4 and all(p.endswith(",nan") for p in placements)
    assert sorted(c["method"] for c in sp["cells"]) == ["diffusion"] * 4 + ["gaf"] * 4
    report = {"errors": {}, "seconds": 1.0, "spatial": sp}
    write_report(report, runner, tmp_path / "results.md", "python scripts/reproduce.py --budget smoke")
    text = (tmp_path / "results.md").read_text()
    assert "## Spatial generalisation: push_button" in text and "- gaf: 4/4 grid positions succeeded" in text
    assert (tmp_path / "results" / "spatial.png").is_file()
