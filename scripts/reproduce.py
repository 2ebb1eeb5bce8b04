#!/usr/bin/env python
"""Reproduce the paper's claims on the gaf PyBullet suite and write ``docs/results.md``.

    .venv/bin/python scripts/reproduce.py --budget {smoke,cpu,gpu} [--out runs/reproduce]

Sections (each number is written by this script from a run, with the command, budget, machine, date):

1. Reconstruction: PSNR / SSIM / LPIPS of current and future novel views per task (the paper's
   Table II layout) on held-out episodes, beside the paper's RLBench figures (a different benchmark).
2. Success rates per task (Table I layout): LeRobot's ``diffusion`` policy on the same demos, GAF without
   the world model (``--policy.use_world_model=false``), GAF without refinement (the world-model stage's
   init action), and full GAF, beside two reference rows run through the same env on the same seeds
   (``hold_still``: the current EE pose; ``random``: uniform in the action box). Training on ``demos``
   demos per task, testing on ``eval_seeds`` unseen seeds (disjoint from the demos' seeds), the same
   seeds for every arm. Every rate is ``k/n`` with its Wilson 95 % interval; full GAF is compared with
   each other arm by McNemar's exact test on the paired seeds (and Fisher's exact test, unpaired).
3. Multi-task: one GAF policy trained on 4 tasks, evaluated per task.
4. Spatial generalisation: success over a grid of object positions, drawn as a picture with the
   training demos' positions.

Training: every acting arm (GAF refiner, GAF w/o world model, diffusion) trains ``policy_steps`` steps
with the same learning rate, cosine schedule and warm-up fraction; the world-model stage trains
``world_model_steps`` with the same warm-up fraction (``Budget.schedule_args``). With ``token_steps`` the
world model's gripper token is then fitted on its frozen network and the wrist camera
(``python -m gaf.token_fit``, held out on the task's test demos), and the GAF arms use that world model.

Budgets: ``smoke`` runs in minutes and checks the script end to end (its numbers mean nothing);
``cpu`` is ``gafdata demo``'s sizes with 40 rollouts per arm, about 95 min on 2 idle cores (push_button's
sections about 63, the multi-task section about 30); ``gpu`` is the full protocol (20 demos per task,
100 unseen seeds per task, all nine tasks) for a CUDA machine.

Every step is a command a user could type (``gafdata sim/convert``, ``lerobot-train``,
``python -m gaf.token_fit``, ``lerobot-eval``); logs go to ``<out>/logs``. Finished steps are skipped on a
rerun (``--fresh`` redoes everything), so an interrupted run continues; a folder made with another budget's
sizes is refused in one line (exit status 2) rather than mixed in.

This script holds the budgets and writes the report; the protocol runs in :mod:`gaf.reproduction` on the
pipeline runner that ``gafdata demo`` uses too (:mod:`gaf.pipeline`), the statistics are :mod:`gaf.stats`.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from gaf.reproduction import METHODS, REFERENCES, Budget, Reproduction
from gaf.stats import format_p, format_rate, wilson_interval
from gafdata.errors import GafDataError

REPO = Path(__file__).resolve().parents[1]

ALL_TASKS = [
    "toilet_seat_down", "open_grill", "close_grill", "close_fridge", "phone_on_base",
    "lift_lid", "close_microwave", "push_button", "close_laptop",
]  # fmt: skip
MULTI_TASKS = ["toilet_seat_down", "close_microwave", "lift_lid", "close_laptop"]
RECON_TASKS = ["close_microwave", "toilet_seat_down", "lift_lid"]

# The paper's figures (RLBench, not our suite): Table I success %, Table II reconstruction.
PAPER_SUCCESS = {
    "diffusion": {"toilet_seat_down": 39, "open_grill": 20, "close_grill": 36, "close_fridge": 16,
                  "phone_on_base": 23, "lift_lid": 81, "close_microwave": 62, "push_button": 61,
                  "close_laptop": 64},
    "gaf_no_world_model": {"toilet_seat_down": 57, "open_grill": 16, "close_grill": 49, "close_fridge": 27,
                           "phone_on_base": 31, "lift_lid": 94, "close_microwave": 79, "push_button": 58,
                           "close_laptop": 51},
    "gaf": {"toilet_seat_down": 71, "open_grill": 26, "close_grill": 55, "close_fridge": 42,
            "phone_on_base": 35, "lift_lid": 100, "close_microwave": 85, "push_button": 61,
            "close_laptop": 69},
}  # fmt: skip
PAPER_RECON = {
    "close_microwave": {"now": (27.0986, 0.7976, 0.1291), "future": (24.5881, 0.7650, 0.1489)},
    "toilet_seat_down": {"now": (28.1652, 0.7779, 0.1352), "future": (27.2951, 0.7655, 0.1456)},
    "lift_lid": {"now": (28.4912, 0.7705, 0.1286), "future": (27.0150, 0.7483, 0.1413)},
}
PAPER_MULTI = {"diffusion": [55, 50, 39, 18], "gaf": [59, 85, 57, 79]}

BUDGETS: dict[str, Budget] = {
    "smoke": Budget(
        tasks=["push_button"], recon_tasks=["push_button"], multi_tasks=["push_button", "close_laptop"],
        demos=1, test_demos=1, eval_seeds=1, world_model_steps=2, policy_steps=2, token_steps=2, policy_lr=3e-4,
        world_model_lr=1e-3, warmup_fraction=0.1, batch_size=2, model_size="tiny", image_size=32, n_novel=1,
        grid=2, eval_episode_length=8,
        extra_train=["--policy.lpips_weight=0"],
        diffusion_extra=["--policy.noise_scheduler_type=DDIM", "--policy.num_inference_steps=2"],
    ),
    "cpu": Budget(
        # One task with 40 paired seeds per arm rather than three with 5: intervals narrow enough to
        # tell arms apart (Wilson half-width <= 0.16 at n = 40). The sizes are gafdata demo's (20 demos,
        # 128 px, batch 2, 150 world-model steps, a 1500-step wrist token fit, 300 steps per acting arm);
        # the reconstruction is push_button's own world model, held out on its test demos.
        tasks=["push_button"], recon_tasks=["push_button"],
        multi_tasks=MULTI_TASKS, demos=20, test_demos=2, eval_seeds=40, multi_eval_seeds=5,
        world_model_steps=150, policy_steps=300, token_steps=1500, policy_lr=3e-4, world_model_lr=1e-3,
        warmup_fraction=0.1, batch_size=2, model_size="tiny", image_size=128, n_novel=4, grid=3,
        extra_train=["--policy.lpips_weight=0"],
        # LeRobot's default diffusion UNet (down_dims 512-2048, ~250M parameters, horizon 64, 100 DDPM
        # steps) runs 6-8 s per training step on 2 cores; a 4x narrower one with DDIM fits the hour.
        diffusion_extra=["--policy.down_dims=[128,256,512]", "--policy.horizon=16", "--policy.n_action_steps=8",
                         "--policy.noise_scheduler_type=DDIM", "--policy.num_inference_steps=10"],
    ),
    "gpu": Budget(
        # The paper's rates: world model 2e-5, refiner 1e-4 (also LeRobot diffusion's default), with
        # 500 warm-up steps of 100k.
        tasks=ALL_TASKS, recon_tasks=RECON_TASKS, multi_tasks=MULTI_TASKS, demos=20, test_demos=5,
        eval_seeds=100, world_model_steps=50_000, policy_steps=100_000, token_steps=3000, policy_lr=1e-4,
        world_model_lr=2e-5,
        warmup_fraction=0.005, batch_size=8, model_size="large", image_size=128, n_novel=4, grid=7, device="cuda",
    ),
}  # fmt: skip

# ── the report ──────────────────────────────────────────────────────────


def _fmt(v: Any, nd: int = 1) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def plot_spatial(spatial: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = sorted({c["method"] for c in spatial["cells"]})
    fig, axes = plt.subplots(1, max(1, len(methods)), figsize=(4.2 * max(1, len(methods)), 4), squeeze=False)
    for ax, method in zip(axes[0], methods, strict=False):
        cells = [c for c in spatial["cells"] if c["method"] == method]
        ok = [c for c in cells if c["success"]]
        bad = [c for c in cells if not c["success"]]
        ax.scatter([c["x"] for c in ok], [c["y"] for c in ok], c="tab:red", s=90, label="success")
        ax.scatter([c["x"] for c in bad], [c["y"] for c in bad], c="tab:blue", s=90, label="failure")
        tr = spatial.get("train_xy") or []
        if tr:
            ax.scatter([p[0] for p in tr], [p[1] for p in tr], marker="*", c="purple", s=140, label="training demo")
        ax.set_title(f"{method}: {len(ok)}/{len(cells)}")
        ax.set_xlabel("x (m, world)")
        ax.set_ylabel("y (m, world)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"Spatial generalisation, {spatial['task']}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_success(success: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tasks = list(success)
    rows = [*METHODS, *REFERENCES]
    fig, ax = plt.subplots(figsize=(max(5, 1.4 * len(tasks) + 2), 3.4))
    w = 0.8 / len(rows)
    for k, (m, label) in enumerate(rows):
        cells = [success[t].get(m) or {} for t in tasks]
        vals = np.array([c.get("pc_success", np.nan) for c in cells], dtype=float)
        ci = np.array([wilson_interval(sum(c["successes"]), len(c["successes"])) if c.get("successes")
                       else (np.nan, np.nan) for c in cells]).reshape(-1, 2) * 100  # fmt: skip
        x = np.arange(len(tasks)) + (k - (len(rows) - 1) / 2) * w
        ax.bar(x, vals, w, label=label)
        ax.vlines(x, ci[:, 0], ci[:, 1], colors="black", linewidth=1)  # Wilson 95 % interval
    ax.set_xticks(np.arange(len(tasks)), tasks, rotation=20, fontsize=8)
    ax.set_ylabel("success (%, bars: Wilson 95 % CI)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _commit() -> str:
    """This checkout's commit (short), with ``+changes`` when the working tree differs; ``unknown`` outside git."""
    import subprocess

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()

    try:
        head = git("rev-parse", "--short", "HEAD")
        return head + ("+changes" if git("status", "--porcelain", "--untracked-files=no") else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _report_header(report: dict[str, Any], runner: Reproduction, cmdline: str) -> list[str]:
    """The report's title, provenance (command, date, budget, machine) and the budget's sizes."""
    machine = f"{platform.node() or 'unknown'}, {platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    try:
        import torch

        if torch.cuda.is_available():
            machine += f", {torch.cuda.get_device_name(0)}"
    except ImportError:
        pass
    date = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# Reproduction report",
        "",
        f"Written by `{cmdline}` on {date} at commit {_commit()}. Budget **{runner.budget_name}**; machine:",
        f"{machine}; wall time of this invocation {report['seconds'] / 60:.1f} min. Every number below comes from",
        "this run (steps finished by an earlier invocation with the same `--out` are reused, not redone).",
        "",
    ]
    if runner.budget_name == "smoke":
        lines += [
            "> **Smoke budget**: a few training steps and one episode per cell. It checks that the whole",
            "> protocol runs; its numbers are **not** results. Run `--budget cpu` or `--budget gpu`.",
            "",
        ]
    sizes = ", ".join(f"{k}={v}" for k, v in asdict(runner.b).items() if not k.endswith(("_train", "_extra")))
    lines += [
        "Budget: " + sizes + ".",
        "",
        "Our suite is PyBullet (Franka Panda, procedural fixtures), **not RLBench**: the paper's figures are",
        "shown beside ours for orientation only; they are a different benchmark.",
        "",
    ]
    return lines


def _recon_lines(rec: dict[str, Any], figdir: Path, report_dir: Path) -> list[str]:
    """Reconstruction section (Table II layout) beside the paper's figures, with one render per task."""
    lines = ["## Reconstruction (Table II layout): held-out episodes, novel views", ""]
    lines += [
        "| task | view | PSNR ↑ | SSIM ↑ | LPIPS ↓ | paper PSNR | paper SSIM | paper LPIPS |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for task, m in rec.items():
        for when, paper_key in (("current", "now"), ("future", "future")):
            p = PAPER_RECON.get(task, {}).get(paper_key, (None, None, None))
            lines.append(
                f"| {task} | {when} | {_fmt(m.get(f'{when}_psnr'), 2)} | {_fmt(m.get(f'{when}_ssim'), 3)} | "
                f"{_fmt(m.get(f'{when}_lpips'), 3)} | {_fmt(p[0], 2)} | {_fmt(p[1], 3)} | {_fmt(p[2], 3)} |"
            )
    n = next(iter(rec.values())).get("pairs")
    lines += [
        "",
        f"Pairs evaluated per task: {n}. LPIPS is – when the VGG weights are not in the local torch cache.",
        "",
        "The same pairs at t + dt against the static copy (the Gaussians at t rendered into the future views),",
        "in the gripper's region (its mesh at the recorded pose; at t, whether the gripper is reconstructed at",
        "all), the paired gain there with its 95 % bootstrap interval over pairs, and the init action's",
        "end-effector error:",
        "",
        "| task | future PSNR | static copy | gripper region at t | at t + dt | static copy there "
        "| gain (95 % CI) | init action (mm) | hold still (mm) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for task, m in rec.items():
        gain = m.get("gripper_gain")
        shown = "–" if not gain else (
            f"{gain['mean']:+.2f} ({gain['ci95_pairs'][0]:+.2f} to {gain['ci95_pairs'][1]:+.2f}, n {gain['n']})"
        )
        lines.append(
            f"| {task} | {_fmt(m.get('future_psnr'), 2)} | {_fmt(m.get('future_psnr_static'), 2)} | "
            f"{_fmt(m.get('current_psnr_gripper'), 2)} | "
            f"{_fmt(m.get('future_psnr_gripper'), 2)} | {_fmt(m.get('future_psnr_gripper_static'), 2)} | "
            f"{shown} | {_fmt(m.get('init_action_mm'))} | {_fmt(m.get('hold_still_mm'))} |"
        )
    lines.append("")
    shown = [t for t in rec if (figdir / f"renders_{t}").is_dir()]
    for t in shown:
        pngs = sorted((figdir / f"renders_{t}").glob("*.png"))[:1]
        for png in pngs:
            lines.append(f"![{t} current and future renders]({png.relative_to(report_dir)})")
    lines.append("")
    return lines


def _token_lines(results: dict[str, Any]) -> list[str]:
    """The gripper-token fits (``gaf.token_fit``) of this run: held-out end-effector error at t + dt."""
    fits = {k.split("/", 1)[1]: v for k, v in results.items() if k.startswith("token/")}
    if not fits:
        return []
    lines = [
        "## Gripper token fit: end-effector motion over dt on held-out pairs",
        "",
        "Each world model's images-only gripper token fitted on its frozen network (`python -m gaf.token_fit`),",
        "scored on pairs of episodes it was not fitted on (the task's test demos; multi-task: the last demo).",
        "",
        "| world model | held-out pairs | token error (mm) | hold still (mm) | ratio | at frame 0 (mm) "
        "| hold still at frame 0 (mm) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in fits.items():
        a = r["after"]
        lines.append(
            f"| {name} | {r['n_held_out']} | {a['held_out_mm']:.1f} | {a['held_out_hold_mm']:.1f} | "
            f"{a['held_out_mm'] / a['held_out_hold_mm']:.3f} | {_fmt(a.get('held_out_first_mm'))} | "
            f"{_fmt(a.get('held_out_first_hold_mm'))} |"
        )
    return [*lines, ""]


def _success_table(suc: dict[str, Any], head: str) -> list[str]:
    """Success rates ``k/n`` with Wilson intervals, one row per arm and reference, pooled over tasks."""
    lines = ["## Success rates (Table I layout) over unseen seeds", ""]
    lines += [
        "Each cell is `k/n (rate %, 95 % CI lo–hi)`: k successes in n episodes, Wilson score interval.",
        "Every arm ran the same n seeds of each task, none of them a training demo's seed.",
        "",
    ]
    lines += [head, "|" + "---|" * (len(suc) + 2)]
    for m, label in [*METHODS, *REFERENCES]:
        cells = [suc[t].get(m) for t in suc]
        pooled = [x for c in cells if c for x in c.get("successes") or []]
        row = [format_rate(c) for c in cells] + [format_rate({"successes": pooled})]
        lines.append(f"| {label} | " + " | ".join(row) + " |")
    return lines


def _tests_table(suc: dict[str, Any]) -> list[str]:
    """GAF (full) against every other arm: discordant pairs, McNemar's and Fisher's p-values."""
    lines = [
        "",
        "GAF (full) against each arm on the paired seeds: `a/b` = seeds only GAF / only the other arm",
        "solved; McNemar's exact test (two-sided binomial on those discordant pairs) and, unpaired,",
        "Fisher's exact test on the two totals.",
        "",
        "| task | GAF (full) vs | paired n | GAF only / other only | McNemar p | Fisher p |",
        "|---|---|---|---|---|---|",
    ]
    labels = dict([*METHODS, *REFERENCES])
    for t, cell in suc.items():
        for m, tst in (cell.get("tests") or {}).items():
            lines.append(
                f"| {t} | {labels.get(m, m)} | {tst['n_paired']} | {tst['a_only']}/{tst['b_only']} | "
                f"{format_p(tst['p_mcnemar'])} | {format_p(tst['p_fisher'])} |"
            )
    return lines


def _clipped_lines(suc: dict[str, Any]) -> list[str]:
    """Actions clipped to the env's workspace box per arm (none when no arm logged clipped steps)."""
    clip_rows = []
    for m, label in [*METHODS, *REFERENCES]:
        per = [c for t in suc for c in (suc[t].get(m) or {}).get("clipped_steps") or [] if c is not None]
        if per:
            clip_rows.append(f"| {label} | {sum(per)} | {sum(c > 0 for c in per)}/{len(per)} |")
    if not clip_rows:
        return []
    return [
        "",
        "Actions clipped to the env's workspace box (`info['clipped_steps']`, all tasks):",
        "",
        "| method | clipped steps | episodes with a clipped step |",
        "|---|---|---|",
        *clip_rows,
    ]


def _success_lines(suc: dict[str, Any], b: Budget, figdir: Path) -> list[str]:
    """Success section: rates, paired tests, clipped actions, the paper's rates and the bar chart."""
    head = "| method | " + " | ".join(suc) + " | all tasks |"
    lines = _success_table(suc, head) + _tests_table(suc) + _clipped_lines(suc)
    lines += ["", "Paper (RLBench, 20 demos, 100 test poses per task):", ""]
    lines += [head, "|" + "---|" * (len(suc) + 2)]
    for m, label in METHODS:
        if m in PAPER_SUCCESS:
            vals = [PAPER_SUCCESS[m].get(t) for t in suc]
            lines.append(f"| {label} | " + " | ".join(_fmt(v) for v in vals) + " | |")
    n_ep = next(iter(suc.values())).get("gaf", {}).get("n_episodes")
    lines += ["", f"Episodes per cell: n = {n_ep}; demos per task for training: {b.demos}.", ""]
    plot_success(suc, figdir / "success.png")
    lines += ["![success rates](results/success.png)", ""]
    return lines


def _multitask_lines(mt: dict[str, Any]) -> list[str]:
    """Multi-task section: the one policy's rate per task, beside the paper's when the tasks are its."""
    lines = ["## Multi-task: one GAF policy trained on " + ", ".join(mt), ""]
    lines += ["| | " + " | ".join(mt) + " | all tasks |", "|" + "---|" * (len(mt) + 2)]
    pooled = [x for t in mt for x in mt[t].get("successes") or []]
    lines.append(
        "| GAF (ours, this run) | "
        + " | ".join(format_rate(mt[t]) for t in mt)
        + f" | {format_rate({'successes': pooled})} |"
    )
    if list(mt) == MULTI_TASKS:
        for m in ("diffusion", "gaf"):
            lines.append(f"| paper {m} (RLBench) | " + " | ".join(str(v) for v in PAPER_MULTI[m]) + " | |")
    lines.append("")
    return lines


def _spatial_lines(sp: dict[str, Any], figdir: Path) -> list[str]:
    """Spatial section: grid positions solved per arm and the picture."""
    plot_spatial(sp, figdir / "spatial.png")
    lines = [f"## Spatial generalisation: {sp['task']}", ""]
    for m in sorted({c["method"] for c in sp["cells"]}):
        cells = [c for c in sp["cells"] if c["method"] == m]
        lines.append(f"- {m}: {sum(c['success'] for c in cells)}/{len(cells)} grid positions succeeded")
    lines += ["", "![spatial generalisation](results/spatial.png)", ""]
    return lines


def write_report(report: dict[str, Any], runner: Reproduction, path: Path, cmdline: str) -> None:
    """Write the markdown report of ``report`` (:meth:`Reproduction.run`'s) to ``path``, its pictures to
    ``path.parent / "results"``."""
    figdir = path.parent / "results"
    lines = _report_header(report, runner, cmdline)
    if report.get("recon"):
        lines += _recon_lines(report["recon"], figdir, path.parent)
    lines += _token_lines(runner.results)
    if report.get("success"):
        lines += _success_lines(report["success"], runner.b, figdir)
    if report.get("multitask"):
        lines += _multitask_lines(report["multitask"])
    sp = report.get("spatial")
    if sp and sp.get("cells"):
        lines += _spatial_lines(sp, figdir)
    if report["errors"]:
        lines += ["## Steps that failed", ""]
        lines += [f"- `{k}`: {v}" for k, v in report["errors"].items()]
        lines.append("")
    lines += [
        "## Commands this run executed",
        "",
        "Including those of earlier invocations with the same budget and `--out`, whose finished steps were reused.",
        "",
        "```",
    ]
    lines += runner.commands or ["(all steps were cached from an earlier run of the same budget)"]
    lines += ["```", ""]
    path.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget", choices=list(BUDGETS), required=True)
    ap.add_argument("--out", type=Path, default=None, help="working folder (default runs/reproduce-<budget>)")
    ap.add_argument("--results", type=Path, default=REPO / "docs" / "results.md", help="report to write")
    ap.add_argument("--sections", default="success,recon,multitask,spatial", help="comma-separated subset")
    ap.add_argument("--fresh", action="store_true", help="ignore results cached by an earlier run")
    args = ap.parse_args(argv)
    out = args.out or REPO / "runs" / f"reproduce-{args.budget}"
    try:
        figdir = args.results.parent / "results"
        runner = Reproduction(args.budget, BUDGETS[args.budget], out, args.fresh, figdir=figdir)
    except GafDataError as e:
        print(f"reproduce: {e}", file=sys.stderr)
        return 2
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    report = runner.run(sections)
    cmdline = "python scripts/reproduce.py " + " ".join(argv if argv is not None else sys.argv[1:])
    args.results.parent.mkdir(parents=True, exist_ok=True)
    write_report(report, runner, args.results, cmdline)
    (out / "report.json").write_text(json.dumps(report, indent=1, default=str) + "\n")
    print(f"wrote {args.results}" + (f" ({len(report['errors'])} step(s) failed)" if report["errors"] else ""))
    return 1 if report["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
