"""``gafdata convert --engine ray``: one Ray task per recording (or episode group), shards merged by LeRobot.

The converter of the inputs' kind splits them into :class:`~gafdata.shards.Shard` s (its ``shards``
function; one per input otherwise). Each shard is converted by a Ray task (:func:`convert_shard`, one
CPU) with that converter's own ``convert``, into a dataset of its own in a hidden staging folder beside
``--out`` (``.NAME.shards``); :func:`gafdata.shards.merge_shards` checks them, joins them with LeRobot's
``aggregate_datasets`` and publishes the result atomically. The staging folder is removed in the end,
whatever happened.

Failures:

- a task whose worker dies (SIGKILL, a lost node) is run again by Ray, up to :data:`TASK_RETRIES`
  times; each attempt starts its shard from scratch;
- a recording that fails for a data reason (any :class:`~gafdata.errors.GafDataError`) is reported on
  one line naming it; the other recordings are published and the command exits 1, or, with
  ``--strict``, nothing is published.

Ray: without ``--ray-address`` a local instance is started with ``--workers`` CPUs (default: every
core) and stopped at the end; with ``--ray-address auto|HOST:PORT`` the tasks run on that cluster,
whose nodes need this environment (``uv sync --frozen``) and must see the inputs and ``--out`` at the
same paths (a shared file system). A Ray session this process already started (``ray.init``) is used
as it is.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import io
import logging
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gafdata.errors import ConversionError, GafDataError, one_line
from gafdata.shards import Shard, ShardDataset, aggregate_into, prepare_merge, publish_merged, shard_groups

log = logging.getLogger(__name__)

#: How often Ray runs a task again whose worker died (Ray's ``max_retries``).
TASK_RETRIES = 3
#: From this many shards on, the merge has two levels: groups of about sqrt(n) shards joined by Ray tasks
#: at once, then the groups (LeRobot's merge costs about a second per dataset it joins, in one process).
TREE_MERGE_FROM = 16
#: Common options (:class:`converters.options.CommonOptions`) every shard is converted with, whatever the
#: command line says: a fresh shard of its own, one worker.
SHARD_OPTIONS = {"overwrite": False, "resume": False, "workers": 1}


def staging_path(out: Path) -> Path:
    """The hidden folder beside ``out`` that holds the shard datasets while they are converted."""
    return out.parent / f".{out.name}.shards"


def _absolute(value: Any) -> Any:
    """A path that exists, made absolute (a task may run on another node, in another folder); else as is
    (a Hub repo id, an option that is no path)."""
    if isinstance(value, str | Path) and str(value) and Path(value).exists():
        return str(Path(value).absolute())
    return value


def absolute_options(options: Any) -> Any:
    """``options`` (a converter's options dataclass) with every file it names (its
    :class:`~pathlib.Path` fields, :func:`converters.options.input_files`) made absolute where it exists."""
    changes = {
        f.name: v.absolute()
        for f in dataclasses.fields(options)
        if isinstance(v := getattr(options, f.name), Path) and v.exists()
    }
    return dataclasses.replace(options, **changes)


def shard_options(options: Any, shard: Shard) -> Any:
    """The options one shard is converted with: the command's, :data:`SHARD_OPTIONS` on their ``common``
    part, and the shard's own (``shard.options``, e.g. its ``lerobot_episodes``)."""
    common = dataclasses.replace(options.common, **SHARD_OPTIONS)
    return dataclasses.replace(options, common=common, **shard.options)


def plan_shards(mod: Any, inputs: Sequence[str], options: Any, parts: int) -> list[Shard]:
    """The converter's shards of ``inputs`` (``mod.shards(inputs, options, parts)``), else one per input,
    their inputs made absolute; ``parts`` is about how many tasks can run at once (a converter that
    groups episodes uses it)."""
    if hasattr(mod, "shards"):
        shards = list(mod.shards(list(inputs), options, parts))
    else:
        shards = [Shard(str(i), [str(i)]) for i in inputs]
    if not shards:
        raise ConversionError(f"{' '.join(map(str, inputs))}: nothing to convert")
    return [Shard(s.label, [_absolute(i) for i in s.inputs], s.options) for s in shards]


# ── the task ─────────────────────────────────────────────────────────────
class _Warnings(logging.Handler):
    """Collects the warnings a shard's conversion logs, for the driver to print with its label."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(one_line(record.getMessage()))


def _next_attempt(out: Path) -> int:
    """Count this attempt at converting the shard ``out`` (a file beside it survives a killed worker)."""
    counter = out.parent / f".{out.name}.attempts"
    try:
        attempt = int(counter.read_text()) + 1
    except (OSError, ValueError):
        attempt = 1
    counter.write_text(str(attempt))
    return attempt


def convert_shard(kind: str, shard: Shard, options: Any, out: str) -> dict[str, Any]:
    """Convert one shard into the dataset ``out`` with ``converters.<kind>.convert`` (runs in a Ray task).

    ``options`` are the command's options for that converter (its options dataclass; picklable), applied
    with :func:`shard_options`. Returns ``label``, ``ok``, ``error`` (one
    line, or ``None``), ``root``, ``attempts``, ``seconds`` and the ``warnings`` it logged. Data errors
    are returned, not raised, so that Ray does not run the task again for them.
    """
    from gafdata.writer import _remove, partial_path

    t0 = time.perf_counter()
    root = Path(out)
    attempts = _next_attempt(root)
    for stale in (root, partial_path(root)):  # what an attempt killed before this one left
        _remove(stale)
    collect = _Warnings()
    logging.getLogger().addHandler(collect)
    error: str | None = None
    try:
        mod = importlib.import_module(f"converters.{kind}")
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            mod.convert(list(shard.inputs), root, shard_options(options, shard))  # its output stays in the task
    except GafDataError as e:
        error = one_line(str(e))
    except Exception as e:
        error = f"internal error: {type(e).__name__}: {one_line(str(e))} (rerun it alone with GAF_DEBUG=1, report it)"
    finally:
        logging.getLogger().removeHandler(collect)
    if error is not None:
        _remove(root)
        _remove(partial_path(root))
    return {
        "label": shard.label,
        "ok": error is None,
        "error": error,
        "root": str(root),
        "attempts": attempts,
        "seconds": time.perf_counter() - t0,
        "warnings": collect.lines,
    }


# ── the driver ───────────────────────────────────────────────────────────
def start_ray(address: str | None, workers: int | None) -> bool:
    """Connect to the cluster at ``address``, or start a local instance with ``workers`` CPUs (default
    every core); returns whether this call started the session (then :func:`stop_ray` ends it)."""
    import ray

    if ray.is_initialized():
        return False
    quiet = {"logging_level": logging.WARNING, "log_to_driver": False}
    if address:
        _check_reachable(address)
    try:
        if address:
            ray.init(address=address, **quiet)
        else:
            ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False, **quiet)
    except (ConnectionError, RuntimeError, ValueError) as e:
        where = f"--ray-address {address}" if address else "a local Ray instance"
        raise ConversionError(
            f"{where}: Ray did not start ({type(e).__name__}: {one_line(str(e))[:200]}); "
            + ("check the address (`ray status` on the head node) or leave --ray-address out" if address
               else "check `ray start --head` on this machine")
        ) from e  # fmt: skip
    return True


def _check_reachable(address: str) -> None:
    """Refuse a ``HOST:PORT`` nobody answers on at once (Ray itself retries for minutes); ``auto`` and
    ``ray://`` addresses are left to Ray."""
    import socket

    host, sep, port = address.rpartition(":")
    if address == "auto" or "://" in address or not sep or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as e:
        raise ConversionError(
            f"--ray-address {address}: no Ray head answers there ({e.strerror or type(e).__name__}); start one with "
            "`ray start --head` on that machine, check the host and port, or leave --ray-address out"
        ) from e


def stop_ray() -> None:
    import ray

    ray.shutdown()


def _failure_text(shard: Shard, error: str) -> str:
    """``error`` naming the shard's recording (as most converter messages already do)."""
    return error if shard.label in error else f"{shard.label}: {error}"


def run_tasks(
    kind: str, shards: Sequence[Shard], options: Any, staging: Path, in_flight: int | None
) -> list[dict[str, Any]]:
    """Run :func:`convert_shard` for every shard as Ray tasks (at most ``in_flight`` at once); returns
    their results in shard order. A task Ray gave up on (its worker died every time) is a failure."""
    import ray
    from ray.exceptions import RayError
    from tqdm import tqdm

    task = ray.remote(num_cpus=1, max_retries=TASK_RETRIES)(convert_shard)
    results: list[dict[str, Any] | None] = [None] * len(shards)
    waiting = list(enumerate(shards))
    running: dict[Any, int] = {}
    limit = in_flight or len(shards)
    bar = tqdm(total=len(shards), desc="convert (ray)", unit="rec", file=sys.stderr)
    try:
        while waiting or running:
            while waiting and len(running) < limit:
                i, shard = waiting.pop(0)
                running[task.remote(kind, shard, options, str(staging / f"{i:06d}"))] = i
            done, _ = ray.wait(list(running), num_returns=1)
            for ref in done:
                i = running.pop(ref)
                try:
                    results[i] = ray.get(ref)
                except RayError as e:
                    results[i] = {
                        "label": shards[i].label,
                        "ok": False,
                        "error": f"its Ray task failed after {TASK_RETRIES} retries ({type(e).__name__}: "
                        f"{one_line(str(e))[:200]})",
                        "attempts": TASK_RETRIES + 1,
                        "warnings": [],
                    }
                bar.update()
    except BaseException:
        for ref in running:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        raise
    finally:
        bar.close()
    return [r for r in results if r is not None]


def report(shards: Sequence[Shard], results: Sequence[dict[str, Any]], strict: bool) -> list[ShardDataset]:
    """Print each failed recording on one line (and each shard's warnings); returns the shards to merge.

    Raises :class:`ConversionError` when nothing can be published: every recording failed (one line
    when they all failed alike), or one failed under ``strict``.
    """
    failed = [(s, r) for s, r in zip(shards, results, strict=True) if not r["ok"]]
    for shard, r in zip(shards, results, strict=True):
        for line in r.get("warnings", []):
            log.warning("%s", _failure_text(shard, line))
    if len(failed) == len(shards) and len({r["error"] for _s, r in failed}) == 1:  # say it once
        shard, r = failed[0]
        text = _failure_text(shard, r["error"]) if len(shards) == 1 else r["error"]  # an option's mistake
        raise ConversionError(f"{text}; nothing was published")
    for shard, r in failed:
        print(f"gafdata convert: error: {_failure_text(shard, r['error'])}", file=sys.stderr)
    if failed and len(failed) == len(shards):
        raise ConversionError(f"all {len(shards)} recordings failed (listed above); nothing was published")
    if failed and strict:
        raise ConversionError(
            f"{len(failed)} of {len(shards)} recordings failed (listed above); --strict: nothing was published"
        )
    return [ShardDataset(s.label, Path(r["root"]), s.inputs) for s, r in zip(shards, results, strict=True) if r["ok"]]


def merge_group(roots: list[str], dst: str) -> str | None:
    """Join shard datasets into the new dataset ``dst`` (a Ray task of the two-level merge); returns a
    one-line error, or ``None``."""
    from gafdata.writer import _remove

    _remove(Path(dst))  # what a killed attempt left
    try:
        aggregate_into([Path(r) for r in roots], Path(dst), f"gaf/{Path(dst).name}", f"shard group {dst}")
    except GafDataError as e:
        return one_line(str(e))
    return None


def merge_groups(shards: Sequence[ShardDataset], staging: Path, cpus: int) -> list[Path]:
    """What the final merge joins: the shards themselves, or, from :data:`TREE_MERGE_FROM` shards on,
    groups of them (in order) joined by Ray tasks at once, into ``staging``."""
    import ray
    from ray.exceptions import RayError

    if len(shards) < TREE_MERGE_FROM:
        return [s.root for s in shards]
    groups = shard_groups(list(range(len(shards))), min(cpus, math.ceil(math.sqrt(len(shards)))))
    task = ray.remote(num_cpus=1, max_retries=TASK_RETRIES)(merge_group)
    dsts = [staging / f"group_{k:06d}" for k in range(len(groups))]
    refs = [task.remote([str(shards[i].root) for i in g], str(d)) for g, d in zip(groups, dsts, strict=True)]
    try:
        errors = [e for e in ray.get(refs) if e]
    except RayError as e:
        why = f"{type(e).__name__}: {one_line(str(e))[:200]}"
        errors = [f"a merge task failed after {TASK_RETRIES} retries ({why}); nothing was published"]
    if errors:
        raise ConversionError(errors[0])
    return dsts


def _summary(kind: str, cpus: int, results: Sequence[dict[str, Any]], merged: int, seconds: float) -> str:
    """The closing line: shards merged, retried and failed."""
    retried = sum(1 for r in results if r.get("attempts", 1) > 1)
    failed = len(results) - merged
    line = f"gafdata convert: ray: {merged} of {len(results)} shards merged ({kind}, {cpus} CPUs, {seconds:.1f} s)"
    if retried:
        line += f"; {retried} task{'s' * (retried != 1)} retried after {'their' if retried != 1 else 'its'} worker died"
    if failed:
        line += f"; {failed} failed (listed above, not in the dataset)"
    return line


def convert_with_ray(
    mod: Any,
    inputs: Sequence[str],
    out: Path,
    options: Any,
    *,
    workers: int | None = None,
    address: str | None = None,
    strict: bool = False,
    timings: dict[str, Any] | None = None,
) -> tuple[Path, int]:
    """``gafdata convert --engine ray`` with the converter ``mod`` and its ``options`` (dataclass) into
    ``out``; returns the published dataset and how many recordings failed (see the module docstring).

    ``workers``: CPUs of the local Ray instance (None: every core), or the tasks in flight on the cluster
    at ``address`` (``--ray-address``); ``strict``: publish nothing when a recording fails. ``timings``,
    when given, receives the wall seconds of each step (``start_s``, ``tasks_s``, ``merge_s``) and each
    task's ``task_s`` (in shard order), for ``scripts/bench_ray_convert.py``."""
    timings = {} if timings is None else timings
    from gafdata.writer import _remove

    published = Path(out)
    out = published.absolute()
    t0 = time.perf_counter()
    started = start_ray(address, workers)
    timings["start_s"] = time.perf_counter() - t0
    staging = staging_path(out)
    try:
        import ray

        cpus = int(ray.cluster_resources().get("CPU", 1))
        shards = plan_shards(mod, inputs, options, parts=max(1, cpus if workers is None else min(cpus, workers)))
        _remove(staging)
        staging.mkdir(parents=True)
        t1 = time.perf_counter()
        results = run_tasks(mod.KIND, shards, absolute_options(options), staging, workers if address else None)
        timings["tasks_s"] = time.perf_counter() - t1
        timings["task_s"] = [r.get("seconds") for r in results]
        ok = report(shards, results, strict)
        # The dataset's record of its inputs: the command's, less those that failed.
        kept = list(inputs) if len(ok) == len(shards) else list(dict.fromkeys(i for s in ok for i in s.inputs))
        t1 = time.perf_counter()
        meta = prepare_merge(ok, kept)
        roots = merge_groups(ok, staging, cpus)
        publish_merged(roots, meta, out, overwrite=options.common.overwrite)
        timings["merge_s"] = time.perf_counter() - t1
    finally:
        _remove(staging)
        if started:
            stop_ray()
    failed = len(shards) - len(ok)
    print(_summary(mod.KIND, cpus, results, len(ok), time.perf_counter() - t0), file=sys.stderr)
    return published, failed

