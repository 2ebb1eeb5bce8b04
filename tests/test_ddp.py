"""Both training stages on LeRobot's multi-process (DDP) path: 2 CPU processes (gloo), 2 steps each.

The same file is the training driver: ``torchrun --standalone --nproc_per_node 2 tests/test_ddp.py
<lerobot-train args>`` (or ``python tests/test_ddp.py ...`` for one process) runs
``lerobot.scripts.lerobot_train`` with the GAF policy instrumented to write, per rank, to
``$GAF_DDP_RECORD/rank<r>.jsonl``: the dataset indices of every training batch, a fingerprint of every
weight and buffer after every optimizer step, and every checkpoint save. The tests then check that the
ranks saw disjoint samples and stayed identical, that DDP at 2 x 2 equals one process at batch 4 (the
averaged gradients, the weights after one step), that the scene priors agree on ranks whose data
disagree, that the refiner left the world model frozen, that rank 0 alone wrote the checkpoints, and
that the refiner checkpoint runs in ``lerobot-eval``.
"""

from __future__ import annotations

import copy
import faulthandler
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

BIN = Path(sys.executable).parent
HERE = Path(__file__).resolve()
pytestmark = pytest.mark.slow

STAGES = ("world_model", "refiner")
PER_RANK_BATCH = 2
DRIVER_TIMEOUT_S = 240  # per training process


# -- the driver (runs inside each training process) --------------------------------------------------
def _fingerprint(state: dict[str, Any]) -> dict[str, list[float]]:
    """Per tensor of a state dict: ``[sum, sum of |x|]`` in float64 (equal on two ranks iff, in practice,
    the tensors are)."""
    return {k: [float(v.double().sum()), float(v.double().abs().sum())] for k, v in state.items()}


def _optimizer_order(policy: Any) -> list[str]:
    """The names of ``policy.get_optim_params()`` in the optimizer's order (its state's indices)."""
    groups = policy.get_optim_params()
    groups = groups if isinstance(groups, list) and isinstance(groups[0], dict) else [{"params": list(groups)}]
    names = {id(p): n for n, p in policy.named_parameters()}
    return [names[id(p)] for g in groups for p in g["params"]]


def _exit_at_end_training() -> None:
    """Make ``Accelerator.end_training()``, LeRobot's last call, wait for every rank and exit the process
    with status 0, skipping the process group's teardown.

    That teardown can deadlock with gloo (PyTorch 2.11; seen here in about 1 run in 5 of the world-model
    run, a rank stuck after "End of training"): freeing DDP's Reducer as ``train()`` returns destroys the
    process group, whose destructor joins gloo's worker thread while holding the GIL, and that thread
    waits for the GIL to free the tensor of a finished collective. The checkpoints are written by then.
    """
    from accelerate import Accelerator

    def end_training(self: Any) -> None:
        self.wait_for_everyone()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)

    Accelerator.end_training = end_training  # type: ignore[method-assign]


def _drive() -> None:
    """``lerobot-train`` (arguments from ``sys.argv``) with GafPolicy recording to ``$GAF_DDP_RECORD``."""
    import lerobot_policy_gaf.modeling_gaf as modeling
    from lerobot.scripts.lerobot_train import main

    record = Path(os.environ["GAF_DDP_RECORD"])
    record.mkdir(parents=True, exist_ok=True)
    out = (record / f"rank{os.environ.get('RANK', '0')}.jsonl").open("a")

    def emit(**event: Any) -> None:
        out.write(json.dumps(event) + "\n")
        out.flush()

    policy_cls = modeling.GafPolicy
    forward, save = policy_cls.forward, policy_cls._save_pretrained

    def recording_forward(self: Any, batch: dict[str, Any]) -> Any:
        if self.training:
            emit(event="batch", index=[int(i) for i in batch["index"].reshape(-1)])
        return forward(self, batch)

    def update(self: Any) -> None:  # lerobot_train calls policy.update() after each optimizer step
        emit(event="step", fingerprint=_fingerprint(self.state_dict()), optimizer_order=_optimizer_order(self))

    def recording_save(self: Any, *args: Any, **kwargs: Any) -> Any:
        emit(event="save")
        return save(self, *args, **kwargs)

    policy_cls.forward, policy_cls.update, policy_cls._save_pretrained = recording_forward, update, recording_save
    main()


def _scene_priors(out: Path) -> None:
    """One DDP training forward of a world-model GafPolicy (LeRobot's accelerate set-up) on synthetic
    batches whose rig is 0.3 m further away on rank 1; writes, per rank, the priors it set and those its
    own batch alone gives (``out/priors<r>.json``)."""
    import _gaf_synthetic as syn
    import torch
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs
    from lerobot_policy_gaf import GafConfig, GafPolicy

    from gafdata.profile import calibration_layout

    acc = Accelerator(cpu=True, kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)])
    inp, outputs, names = syn.features(32)
    cfg = GafConfig(input_features=inp, output_features=outputs, calibration_names=names, device="cpu",
                    lpips_weight=0.0, n_action_steps=4, dt_frames=4, prior_plane_height=0.0)  # fmt: skip
    torch.manual_seed(0)
    policy = GafPolicy(cfg)
    batch = syn.batch(2, 32, time_steps=2, seed=acc.process_index)
    for cam in cfg.world_model_cameras:  # T_cam_from_world[2, 3]: the rig 0.3 m further along its axes
        batch["observation.calibration"][..., calibration_layout(names)[cam][1][11]] += 0.3 * acc.process_index
    alone = copy.deepcopy(policy.gaf)  # the priors of this rank's first sample at t
    alone.set_scene_priors(policy._camera_tensors(batch, list(cfg.world_model_cameras))[2][0, 0], 0.0)
    model = acc.prepare(policy)
    model.train()
    loss, _ = model(batch)
    acc.backward(loss)
    keys = ("prior_depth", "ray_skip", "plane_prior")
    heads = {"ddp": policy.gaf.heads, "alone": alone.heads}
    record = {name: {k: h.state_dict()[k].tolist() for k in keys} for name, h in heads.items()}
    (out / f"priors{acc.process_index}.json").write_text(json.dumps(record))
    acc.end_training()  # exits (_exit_at_end_training)


if __name__ == "__main__":
    faulthandler.dump_traceback_later(DRIVER_TIMEOUT_S, exit=True)  # a hung collective fails, with its stack
    _exit_at_end_training()
    if sys.argv[1:2] == ["--scene-priors"]:
        _scene_priors(Path(sys.argv[2]))
    else:
        _drive()
    sys.exit(0)


# -- the tests ---------------------------------------------------------------------------------------
def _run(args: list[str], cwd: Path, **env: str) -> None:
    """Run ``args`` with one OpenMP thread per process, offline; raise with the output tail on failure."""
    full_env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "WANDB_MODE": "disabled",
                "HF_HUB_OFFLINE": "1", **env}  # fmt: skip
    proc = subprocess.run(args, cwd=cwd, env=full_env, capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        raise AssertionError(f"{' '.join(args[:4])} failed ({proc.returncode}):\n{proc.stderr[-6000:]}")


def _train(tmp: Path, stage: str, nproc: int, extra: list[str]) -> Path:
    """One training run of ``stage`` on ``nproc`` CPU processes at ``PER_RANK_BATCH * 2 / nproc`` per
    process (the same global batch of 4), 2 steps, a checkpoint after each. Returns its output folder."""
    name = f"{stage}_{nproc}"
    launcher = [str(BIN / "torchrun"), "--standalone", f"--nproc_per_node={nproc}"] if nproc > 1 else [sys.executable]
    _run(
        [
            *launcher,
            str(HERE),
            "--policy.type=gaf",
            f"--policy.stage={stage}",
            "--policy.model_size=tiny",
            "--policy.lpips_weight=0",
            "--policy.scheduler_warmup_steps=0",  # the first step at the full learning rate
            "--dataset.repo_id=local/push_button",
            f"--dataset.root={tmp / 'ds'}",
            "--policy.device=cpu",
            "--steps=2",
            f"--batch_size={PER_RANK_BATCH * 2 // nproc}",
            f"--output_dir={tmp / name}",
            "--policy.push_to_hub=false",
            "--save_freq=1",
            "--log_freq=1",
            "--num_workers=0",
            "--wandb.enable=false",
            *extra,
        ],
        tmp,
        GAF_DDP_RECORD=str(tmp / "record" / name),
    )
    return tmp / name


def _events(tmp: Path, name: str, rank: int, kind: str) -> list[dict[str, Any]]:
    lines = (tmp / "record" / name / f"rank{rank}.jsonl").read_text().splitlines()
    return [e for e in map(json.loads, lines) if e["event"] == kind]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """A 2-episode PyBullet dataset; each stage trained on 2 processes and, for reference, on 1."""
    tmp = tmp_path_factory.mktemp("ddp")
    sim = ["sim", "--task", "push_button", "--episodes", "2", "--out", str(tmp / "demos"), "--size", "32x32"]
    _run([str(BIN / "gafdata"), *sim, "--novel", "1"], tmp)
    _run([str(BIN / "gafdata"), "convert", str(tmp / "demos"), "--out", str(tmp / "ds")], tmp)
    world_model = _train(tmp, "world_model", 2, []) / "checkpoints" / "last" / "pretrained_model"
    _train(tmp, "world_model", 1, [])
    for nproc in (2, 1):
        _train(tmp, "refiner", nproc, [f"--policy.world_model_path={world_model}"])
    return tmp


def _checkpoint(run: Path, step: int, part: str) -> dict[str, Any]:
    from safetensors.torch import load_file

    folder = run / "checkpoints" / f"{step:06d}"
    if part == "model":
        return load_file(str(folder / "pretrained_model" / "model.safetensors"))
    return load_file(str(folder / "training_state" / "optimizer_state.safetensors"))


def test_scene_priors_agree_on_every_rank(tmp_path):
    """Two ranks whose first samples disagree on the rig (0.3 m apart) start from rank 0's priors."""
    _run([str(BIN / "torchrun"), "--standalone", "--nproc_per_node=2", str(HERE), "--scene-priors", str(tmp_path)],
         tmp_path)  # fmt: skip
    r0, r1 = (json.loads((tmp_path / f"priors{r}.json").read_text()) for r in (0, 1))
    assert r0["alone"]["prior_depth"] != pytest.approx(r1["alone"]["prior_depth"], abs=0.1)
    assert r0["ddp"] == r1["ddp"] == r0["alone"]


@pytest.mark.parametrize("stage", STAGES)
def test_ranks_see_disjoint_samples_and_stay_identical(runs, stage):
    name = f"{stage}_2"
    batches = [[e["index"] for e in _events(runs, name, r, "batch")] for r in (0, 1)]
    single = [e["index"] for e in _events(runs, f"{stage}_1", 0, "batch")]
    assert [len(b) for b in (*batches, single)] == [2, 2, 2], batches
    assert not {i for b in batches[0] for i in b} & {i for b in batches[1] for i in b}, "a sample on both ranks"
    for step in range(2):  # each DDP step of 2 x 2 draws the 4 samples of one process's step at batch 4
        assert len(batches[0][step]) == len(batches[1][step]) == PER_RANK_BATCH
        assert sorted(batches[0][step] + batches[1][step]) == sorted(single[step])
    # After every step every weight and buffer (scene priors, EMA, frozen GAF) agrees on both ranks.
    prints = [[e["fingerprint"] for e in _events(runs, name, r, "step")] for r in (0, 1)]
    assert len(prints[0]) == len(prints[1]) == 2
    for step, (p0, p1) in enumerate(zip(*prints, strict=True)):
        assert p0.keys() == p1.keys()
        differ = [k for k in p0 if p0[k] != pytest.approx(p1[k], rel=1e-9, abs=1e-12)]
        assert not differ, f"after step {step + 1} the ranks differ in {differ[:5]}"
    if stage == "world_model":
        assert prints[0][0]["gaf.heads.priors_set"][0] == 1.0  # the priors were set at step 1
    else:
        assert prints[0][1]["ema_updates"][0] == 2.0


def _gradients(run: Path, step: int, order: list[str]) -> dict[str, Any]:
    """Adam's first moment after ``step`` per parameter name (after one step ``(1 - beta1) g``, the
    averaged gradient itself); parameters that never had a gradient have none."""
    state = _checkpoint(run, step, "optimizer")
    return {n: state[f"state/{i}/exp_avg"] for i, n in enumerate(order) if f"state/{i}/exp_avg" in state}


@pytest.mark.parametrize("stage", STAGES)
def test_ddp_step_equals_a_step_at_the_doubled_batch(runs, stage):
    """Against one process at batch 4: the averaged gradient after each of 2 steps, the weights and
    buffers after one step, and the refiner's EMA after two (it averages the weights before and after
    step 1). Where the two runs' gradients differ by more than 1e-3 relative (a residue of rounding,
    e.g. an attention key bias, whose true gradient is 0), Adam's ``g / (|g| + eps)`` makes that up to
    ``lr`` apart, so only that bound is checked there."""
    import torch

    ddp, one = runs / f"{stage}_2", runs / f"{stage}_1"
    order = _events(runs, f"{stage}_1", 0, "step")[0]["optimizer_order"]
    groups = one / "checkpoints" / "000001" / "training_state" / "optimizer_param_groups.json"
    lr = max(g["lr"] for g in json.loads(groups.read_text()))
    grads = {step: (_gradients(ddp, step, order), _gradients(one, step, order)) for step in (1, 2)}
    for g_ddp, g_one in grads.values():
        assert g_ddp.keys() == g_one.keys() and g_one, "the runs' parameters with a gradient differ"
        scale = max(float(g.abs().max()) for g in g_one.values())
        assert scale > 0, "no gradient reached the optimizer"
        for n, g in g_one.items():
            torch.testing.assert_close(g_ddp[n], g, rtol=1e-4, atol=1e-5 * scale, msg=lambda m, n=n: f"{n}: {m}")
    g_ddp, g_one = grads[1]
    noisy = {n: (g_ddp[n] - g).abs() > 1e-3 * g.abs() for n, g in g_one.items()}
    assert sum(int(v.sum()) for v in noisy.values()) < 1e-3 * sum(v.numel() for v in noisy.values())
    noisy |= {"refiner_ema." + n[len("refiner.") :]: v for n, v in noisy.items() if n.startswith("refiner.")}
    for step, prefix in ((1, ""), (2, "refiner_ema.")):  # everything after step 1, the EMA after step 2
        w_ddp, w_one = _checkpoint(ddp, step, "model"), _checkpoint(one, step, "model")
        assert w_ddp.keys() == w_one.keys()
        for k in (k for k in w_one if k.startswith(prefix)):
            a, b = w_ddp[k], w_one[k]
            assert float((a - b).abs().max()) <= 2 * lr, f"step {step}, {k}: further apart than Adam's step"
            keep = ~noisy[k] if k in noisy else torch.ones_like(b, dtype=torch.bool)
            torch.testing.assert_close(a[keep], b[keep], rtol=1e-5, atol=1e-7, msg=lambda m, k=k: f"{k}: {m}")


def test_refiner_keeps_the_world_model_frozen(runs):
    import torch

    wm = _checkpoint(runs / "world_model_2", 2, "model")
    for step in (1, 2):
        ref = _checkpoint(runs / "refiner_2", step, "model")
        gaf = {k for k in ref if k.startswith("gaf.")}
        assert gaf and gaf <= set(wm)
        assert all(torch.equal(ref[k], wm[k]) for k in gaf), f"GAF weights changed at refiner step {step}"


def test_rank_zero_alone_writes_checkpoints_that_lerobot_eval_runs(runs):
    for stage in STAGES:
        name = f"{stage}_2"
        assert len(_events(runs, name, 0, "save")) == 2 and not _events(runs, name, 1, "save")
        assert sorted(p.name for p in (runs / name / "checkpoints").iterdir()) == ["000001", "000002", "last"]
    from gaf_testing import pybullet_eval_args

    out, ckpt = runs / "eval", runs / "refiner_2" / "checkpoints" / "last" / "pretrained_model"
    _run([str(BIN / "lerobot-eval"), *pybullet_eval_args(str(ckpt), out)], runs)
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
