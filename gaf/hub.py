"""Share frame-pair datasets and policy checkpoints through the Hugging Face Hub.

- :func:`push_dataset`: validate a local gaf dataset, render its card (``cards/dataset_card.md``) and a
  contact sheet, and upload everything in **one commit** (a failed push commits nothing and never writes
  into the local dataset; running it again completes it, skipping LFS files already uploaded). The
  LeRobot codebase-version tag (``v3.0``) is set so ``LeRobotDataset(repo_id)`` loads it too.
- :func:`pull_dataset`: download a revision into a hidden folder beside ``out``, validate it, and only
  then rename it into place.
- :func:`push_model`: upload a ``save_pretrained`` checkpoint (what ``lerobot-train`` writes under
  ``checkpoints/<step>/pretrained_model``) with a model card (``cards/model_card.md``); it loads back
  with ``<PolicyClass>.from_pretrained(repo_id)`` / ``--policy.path=repo_id``.

The endpoint and the token are the Hub's: ``HF_ENDPOINT``, ``HF_TOKEN`` or the login cache
(``hf auth login``). Tokens are never printed, logged or written into a card; error messages are scrubbed.

Timeouts: every request gaf makes through ``huggingface_hub`` fails when the server sends or accepts
nothing for ``GAF_HUB_TIMEOUT`` seconds (default :data:`DEFAULT_HUB_TIMEOUT_S`; connecting is bounded by
:data:`CONNECT_TIMEOUT_S`), whatever limit ``huggingface_hub`` passes for the request (none for its
API calls, ``HF_HUB_DOWNLOAD_TIMEOUT`` for downloads). A request that stalls is not retried; refused or
dropped connections are retried by ``huggingface_hub`` (5 times, 1 to 8 s apart). Ctrl-C (or SIGTERM)
stops a push or pull at once: no further request is sent, so nothing is committed.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import shutil
import tempfile
import threading
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from gafdata.errors import GafDataError, ProfileError, one_line
from gafdata.hub_errors import HubError as HubError  # raised by every function here
from gafdata.hub_errors import hub_errors

log = logging.getLogger(__name__)

REPO_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*/[A-Za-z0-9][A-Za-z0-9._-]*$")
#: Files of a checkpoint folder that are uploaded (as ``PreTrainedPolicy.push_model_to_hub`` does).
MODEL_PATTERNS = ("*.safetensors", "*.json", "*.yaml", "*.md")


#: Seconds a Hub request may go without the server sending or accepting a byte (``GAF_HUB_TIMEOUT``).
DEFAULT_HUB_TIMEOUT_S = 60.0
#: Seconds to open a connection to the Hub (at most ``GAF_HUB_TIMEOUT``).
CONNECT_TIMEOUT_S = 10.0

_CANCELLED = threading.Event()  # set by Ctrl-C: every further Hub request fails at once


def hub_timeout_s() -> float:
    """The per-request Hub timeout in seconds: ``GAF_HUB_TIMEOUT`` or :data:`DEFAULT_HUB_TIMEOUT_S`."""
    raw = os.environ.get("GAF_HUB_TIMEOUT", "").strip()
    if not raw:
        return DEFAULT_HUB_TIMEOUT_S
    try:
        value = float(raw)
    except ValueError:
        value = -1.0
    if not value > 0:
        raise GafDataError(f"GAF_HUB_TIMEOUT={raw!r}: must be a positive number of seconds")
    return value


def _bounded_client_class() -> type:
    """An ``httpx.Client`` whose timeouts end a request instead of letting ``huggingface_hub`` retry it, and
    that refuses every request once Ctrl-C was pressed."""
    import httpx

    class HubTimeout(httpx.TransportError):
        """No byte sent or received within the timeout (not retried: the server stalls)."""

    class HubCancelled(httpx.TransportError):
        """The user interrupted the command; no request may reach the Hub any more."""

    def _stopped(e: Exception, request: httpx.Request) -> httpx.TransportError:
        if _CANCELLED.is_set():
            return HubCancelled("interrupted", request=request)
        limits = request.extensions.get("timeout") or {}
        kind = {httpx.ConnectTimeout: "connect", httpx.WriteTimeout: "write"}.get(type(e), "read")
        seconds = limits.get(kind) or hub_timeout_s()
        return HubTimeout(f"{request.method} {request.url.path} timed out: no answer within {seconds:g} s "
                          f"(GAF_HUB_TIMEOUT={hub_timeout_s():g})", request=request)  # fmt: skip

    def _bounded(request: httpx.Request) -> None:
        """Cap the request's timeouts at gaf's: ``huggingface_hub`` passes ``timeout=None`` (no limit at all)
        for its API calls (``repo_info``, which ``snapshot_download`` asks first), and longer limits of its own
        for downloads (``HF_HUB_DOWNLOAD_TIMEOUT``), which would override the client's."""
        bound = hub_timeout_s()
        caps = {"connect": min(bound, CONNECT_TIMEOUT_S), "read": bound, "write": bound, "pool": bound}
        asked = request.extensions.get("timeout") or {}
        request.extensions = {
            **request.extensions,
            "timeout": {k: cap if asked.get(k) is None else min(float(asked[k]), cap) for k, cap in caps.items()},
        }

    class _Stream(httpx.SyncByteStream):
        def __init__(self, inner: Any, request: httpx.Request) -> None:
            self._inner, self._request = inner, request

        def __iter__(self) -> Iterator[bytes]:
            try:
                for chunk in self._inner:
                    if _CANCELLED.is_set():
                        raise HubCancelled("interrupted", request=self._request)
                    yield chunk
            except httpx.TimeoutException as e:
                raise _stopped(e, self._request) from e

        def close(self) -> None:
            self._inner.close()

    class BoundedClient(httpx.Client):
        def send(self, request: httpx.Request, **kwargs: Any) -> httpx.Response:
            if _CANCELLED.is_set():
                raise HubCancelled("interrupted", request=request)
            _bounded(request)
            try:
                response = super().send(request, **kwargs)
            except httpx.TimeoutException as e:
                raise _stopped(e, request) from e
            response.stream = _Stream(response.stream, request)
            return response

    return BoundedClient


def _configure_client() -> None:
    """Point ``huggingface_hub`` at a client with gaf's timeouts (rebuilt when ``GAF_HUB_TIMEOUT`` changes)."""
    import httpx
    from huggingface_hub import set_client_factory

    try:
        from huggingface_hub.utils._http import hf_request_event_hook

        hooks: dict[str, list[Any]] = {"request": [hf_request_event_hook]}
    except ImportError:  # pragma: no cover - another huggingface_hub layout
        hooks = {}
    timeout = hub_timeout_s()
    _CANCELLED.clear()
    if getattr(_configure_client, "timeout", None) == timeout:
        return
    client_class = _bounded_client_class()

    def factory() -> httpx.Client:
        return client_class(
            event_hooks=hooks,
            follow_redirects=True,
            timeout=httpx.Timeout(timeout, connect=min(timeout, CONNECT_TIMEOUT_S)),
        )

    set_client_factory(factory)
    _configure_client.timeout = timeout  # type: ignore[attr-defined]


def interrupted_in_flight() -> bool:
    """Whether Ctrl-C left Hub work of :func:`run_interruptible` running (its threads would hold the exit)."""
    return _CANCELLED.is_set()


def run_interruptible[T](fn: Callable[[], T]) -> T:
    """``fn()`` in a worker thread, so that Ctrl-C in the main thread returns at once: it raises
    ``KeyboardInterrupt`` here and makes every further Hub request of ``fn`` fail (so nothing is committed)."""
    if threading.current_thread() is not threading.main_thread():
        return fn()
    box: dict[str, Any] = {}
    done = threading.Event()  # waited on instead of join(): an interrupted join marks a live thread stopped

    def target() -> None:
        try:
            box["value"] = fn()
        except BaseException as e:  # handed to the caller's thread
            box["error"] = e
        finally:
            done.set()

    threading.Thread(target=target, name="gaf-hub", daemon=True).start()
    try:
        while not done.wait(0.1):
            pass
    except KeyboardInterrupt:
        if not done.is_set():
            _CANCELLED.set()
        raise
    if "error" in box:
        raise box["error"]
    return box["value"]


def check_repo_id(repo_id: str) -> str:
    """``repo_id`` if it reads ``user/name`` (letters, digits, ``.``, ``_``, ``-``); else a one-line error."""
    if not REPO_ID_RE.match(repo_id or "") or ".." in repo_id or repo_id.endswith((".git", ".")):
        raise GafDataError(f"repo id {repo_id!r}: use USER/NAME (letters, digits, '.', '_', '-')")
    return repo_id


def _api():
    from huggingface_hub import HfApi

    _configure_client()
    return HfApi(library_name="gaf")


def _codebase_version(root: Path) -> str | None:
    try:
        return json.loads((root / "meta" / "info.json").read_text()).get("codebase_version")
    except (OSError, json.JSONDecodeError):
        return None


def dataset_files(root: str | Path) -> list[Path]:
    """Files of a dataset folder that make up the published dataset (relative paths, sorted).

    Left out: hidden files and folders (``.cache``, partial conversions), LeRobot's temporary ``images/``
    and a ``README.md`` (the card is rendered fresh on every push).
    """
    root = Path(root)
    out = []
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root)
        if (
            p.is_file()
            and not any(part.startswith(".") for part in rel.parts)
            and rel.parts[0]
            not in (
                "images",
                "README.md",
            )
        ):
            out.append(rel)
    return out


def _check_local_dataset(root: Path) -> None:
    from gafdata.profile import GafMeta

    if not (root / "meta" / "info.json").is_file():
        raise GafDataError(
            f"{root}: not a LeRobot dataset (no meta/info.json); pass the folder `gafdata convert` wrote"
        )
    GafMeta.read(root)  # a clear ProfileError when meta/gaf.json is missing or malformed
    from gafdata.validate import validate_dataset

    problems = validate_dataset(root)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ProfileError(
            f"{root}: not a valid frame-pair dataset: {problems[0]}{more}; run `gafdata validate {root}`"
        )


def _create_and_commit(
    api: Any, repo_id: str, repo_type: str, ops: list[Any], message: str, private: bool, branch: str | None
) -> Any:
    """Create the Hub repo (and ``branch``) if missing, then commit ``ops`` in one commit; its CommitInfo."""
    api.create_repo(repo_id, repo_type=repo_type, private=private, exist_ok=True)
    if branch:
        api.create_branch(repo_id, branch=branch, repo_type=repo_type, exist_ok=True)
    return api.create_commit(repo_id, operations=ops, commit_message=message, repo_type=repo_type, revision=branch)


def push_dataset(
    root: str | Path,
    repo_id: str,
    private: bool = False,
    branch: str | None = None,
    commit_message: str | None = None,
    contact_sheet: bool = True,
    license: str = "apache-2.0",
) -> str:
    """Upload the gaf dataset at ``root`` to the dataset repo ``repo_id`` (created if needed).

    One commit holds the dataset files, ``README.md`` (the card) and ``media/contact_sheet.png``; the
    LeRobot version tag is moved to it. Returns the commit URL. The local folder is only read.
    """
    from huggingface_hub import CommitOperationAdd

    from gaf.cards import CONTACT_SHEET_PATH, render_dataset_card

    root = Path(root)
    check_repo_id(repo_id)
    _check_local_dataset(root)
    files = dataset_files(root)
    with tempfile.TemporaryDirectory(prefix="gaf-push-") as tmp:
        image_path: str | None = None
        sheet = Path(tmp) / "contact_sheet.png"
        if contact_sheet:
            try:
                from gafdata.view import contact_sheet as make_sheet

                make_sheet(root, sheet)
                image_path = CONTACT_SHEET_PATH
            except GafDataError as e:  # e.g. every episode shorter than Δt: push without a picture
                log.warning("no contact sheet for the card: %s", one_line(str(e)))
        card = render_dataset_card(root, repo_id, image_path=image_path, license=license)
        ops = [
            CommitOperationAdd(path_in_repo=rel.as_posix(), path_or_fileobj=str(root / rel)) for rel in files
        ]
        ops.append(CommitOperationAdd(path_in_repo="README.md", path_or_fileobj=card.encode()))
        if image_path:
            ops.append(CommitOperationAdd(path_in_repo=image_path, path_or_fileobj=str(sheet)))
        after = (
            f"nothing was committed and {root} is unchanged; run the same `gafdata push` again "
            "(files already uploaded are not sent twice)"
        )
        api = _api()

        message = commit_message or f"gafdata push: {len(files)} dataset files"
        with hub_errors("push to", repo_id, after):
            info = run_interruptible(lambda: _create_and_commit(api, repo_id, "dataset", ops, message, private, branch))
        version = _codebase_version(root)
        if version:
            from huggingface_hub.errors import RevisionNotFoundError

            def tag() -> None:
                with contextlib.suppress(RevisionNotFoundError):
                    api.delete_tag(repo_id, tag=version, repo_type="dataset")
                api.create_tag(repo_id, tag=version, revision=info.oid, repo_type="dataset")

            with hub_errors("tag", repo_id, "the dataset was pushed but LeRobot may not find its version tag"):
                run_interruptible(tag)
    log.info("pushed %s to %s (%d files)", root, repo_id, len(files))
    return str(info.commit_url)


def pull_dataset(
    repo_id: str,
    out: str | Path,
    revision: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Download the dataset repo ``repo_id`` (at ``revision``) to ``out`` and validate it.

    The download goes into a hidden folder beside ``out``; ``out`` appears only when the dataset is
    complete and valid (the card ``README.md`` and its picture come along). Returns ``out``.
    """
    from huggingface_hub import snapshot_download

    from gafdata.writer import check_output, publish

    _configure_client()

    check_repo_id(repo_id)
    out = Path(out)
    check_output(out, (), overwrite)  # only a gaf dataset is ever replaced
    partial = out.parent / f".{out.name}.pull-partial"
    if partial.exists():
        shutil.rmtree(partial)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with hub_errors("pull of", repo_id, f"nothing was written at {out}"):
            run_interruptible(
                lambda: snapshot_download(repo_id, repo_type="dataset", revision=revision, local_dir=partial)
            )
        shutil.rmtree(partial / ".cache", ignore_errors=True)
        if not (partial / "meta" / "info.json").is_file():
            raise GafDataError(
                f"{repo_id}: not a LeRobot dataset (no meta/info.json in the repo); nothing was written"
            )
        if not (partial / "meta" / "gaf.json").is_file():
            raise ProfileError(
                f"{repo_id}: a LeRobot dataset without the gaf profile (no meta/gaf.json); convert it with "
                f"`gafdata convert {repo_id} --out {out}`"
            )
        from gafdata.validate import validate_dataset

        problems = validate_dataset(partial)
        if problems:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise ProfileError(
                f"{repo_id}: the downloaded dataset is not valid: {problems[0]}{more}; nothing was written"
            )
        publish(partial, out, overwrite)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return out


def find_pretrained_dir(checkpoint: str | Path) -> Path:
    """The ``pretrained_model`` folder (holding ``config.json``) of a checkpoint path.

    Accepts the folder itself, a ``checkpoints/<step>`` folder, or a ``lerobot-train`` output folder
    (then ``checkpoints/last`` is used).
    """
    d = Path(checkpoint)
    for cand in (d, d / "pretrained_model", d / "checkpoints" / "last" / "pretrained_model"):
        if (cand / "config.json").is_file():
            return cand
    raise GafDataError(
        f"{d}: no config.json; pass a saved policy folder (lerobot-train's "
        "outputs/<run>/checkpoints/<step>/pretrained_model, or a save_pretrained folder)"
    )


def _read_metrics(paths: list[str | Path] | None, metrics: Mapping[str, Any] | None) -> dict[str, Any]:
    merged: dict[str, Any] = {}
    for p in paths or []:
        path = Path(p)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError as e:
            raise GafDataError(f"{path}: metrics file not found") from e
        except json.JSONDecodeError as e:
            raise GafDataError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from e
        if not isinstance(data, dict):
            raise GafDataError(f"{path}: metrics must be a JSON object (psnr, ssim, lpips, pc_success, ...)")
        merged.update(data)
    merged.update(metrics or {})
    return merged


def push_model(
    checkpoint_dir: str | Path,
    repo_id: str,
    private: bool = False,
    branch: str | None = None,
    metrics: Mapping[str, Any] | None = None,
    metrics_files: list[str | Path] | None = None,
    commit_message: str | None = None,
) -> str:
    """Upload a policy checkpoint to the model repo ``repo_id`` with a model card; returns the commit URL.

    Works for any LeRobot policy saved with ``save_pretrained`` (GAF or not): the weights
    (``model.safetensors``), ``config.json``, ``train_config.json`` and processor files are uploaded
    unchanged, so ``from_pretrained(repo_id)`` restores the same policy. ``metrics`` / ``metrics_files``
    (``lerobot-eval``'s ``eval_info.json`` or ``{"psnr": .., "ssim": .., "lpips": ..}``) go into the card.
    """
    from fnmatch import fnmatch

    from huggingface_hub import CommitOperationAdd
    from lerobot_policy_gaf.model_card import model_card_from_checkpoint

    check_repo_id(repo_id)
    d = find_pretrained_dir(checkpoint_dir)
    if not any((d / w).is_file() for w in ("model.safetensors", "adapter_model.safetensors")):
        raise GafDataError(f"{d}: no model.safetensors; the checkpoint is incomplete (rerun save_pretrained)")
    try:
        config = json.loads((d / "config.json").read_text())
    except json.JSONDecodeError as e:
        raise GafDataError(f"{d / 'config.json'}: not valid JSON ({e.msg} at line {e.lineno})") from e
    if "type" not in config:
        raise GafDataError(f"{d / 'config.json'}: no policy 'type'; not a LeRobot policy config")
    all_metrics = _read_metrics(metrics_files, metrics)
    card = model_card_from_checkpoint(d, repo_id, all_metrics)
    files = [
        p.relative_to(d)
        for p in sorted(d.rglob("*"))
        if p.is_file() and p.name != "README.md" and any(fnmatch(p.name, pat) for pat in MODEL_PATTERNS)
    ]
    ops = [CommitOperationAdd(path_in_repo=rel.as_posix(), path_or_fileobj=str(d / rel)) for rel in files]
    ops.append(CommitOperationAdd(path_in_repo="README.md", path_or_fileobj=card.encode()))
    api = _api()
    after = f"nothing was committed and {d} is unchanged; run the same `gafdata push-model` again"

    message = commit_message or f"gafdata push-model: {config['type']} policy"
    with hub_errors("push of the model to", repo_id, after):
        info = run_interruptible(lambda: _create_and_commit(api, repo_id, "model", ops, message, private, branch))
    return str(info.commit_url)
