"""Hub failures as one-line :class:`HubError` messages, for every layer that talks to the Hugging Face Hub.

The application's Hub client (``gaf.hub``: push, pull) and the LeRobot converter (downloading a source by
repo id) word the Hub client's exceptions alike through :func:`hub_errors`: what was asked of which repo,
what the Hub answered (its endpoint named, tokens scrubbed) and what to do. ``huggingface_hub`` and
``httpx`` are imported only when a message is worded.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from contextlib import contextmanager

from gafdata.errors import GafDataError, one_line


class HubError(GafDataError):
    """A Hub request failed (network, authentication, missing repo or revision)."""


def scrub(message: str) -> str:
    """``message`` on one line with any token the process knows replaced by ``***``."""
    text = one_line(message)
    try:
        from huggingface_hub import get_token

        secrets = {get_token(), os.environ.get("HF_TOKEN"), os.environ.get("HUGGING_FACE_HUB_TOKEN")}
    except Exception:
        secrets = {os.environ.get("HF_TOKEN")}
    for secret in secrets:
        if secret:
            text = text.replace(secret, "***")
    return re.sub(r"hf_[A-Za-z0-9]{8,}", "hf_***", text)


def _endpoint() -> str:
    from huggingface_hub import constants

    return constants.ENDPOINT


def _no_answer(error: BaseException, where: str) -> str:
    """Why a download found neither the Hub nor a cached copy: offline mode, an HTTP error of the server
    (a 500 is not a missing file), or no connection."""
    from huggingface_hub import constants
    from huggingface_hub.errors import HfHubHTTPError, OfflineModeIsEnabled

    e: BaseException | None = error
    while e is not None:
        if isinstance(e, OfflineModeIsEnabled) or (e is error and constants.HF_HUB_OFFLINE):
            return f"HF_HUB_OFFLINE is set, so {where} was not asked and nothing is cached"
        if isinstance(e, HfHubHTTPError):
            status = getattr(getattr(e, "response", None), "status_code", None)
            return f"{where} answered HTTP {status} (a server error, not a missing file); try again later"
        e = e.__cause__ or e.__context__
    cause = error.__cause__ or error.__context__
    detail = f" ({scrub(f'{type(cause).__name__}: {cause}')[:160]})" if cause else ""
    return f"{where} is unreachable{detail}; check the network and HF_ENDPOINT"


@contextmanager
def hub_errors(action: str, repo_id: str, after: str) -> Iterator[None]:
    """Turn the Hub client's exceptions into one-line :class:`HubError` messages (tokens scrubbed)."""
    from huggingface_hub.errors import (
        EntryNotFoundError,
        HfHubHTTPError,
        LocalEntryNotFoundError,
        RepositoryNotFoundError,
        RevisionNotFoundError,
    )

    where = f"{_endpoint()}"
    try:
        yield
    except GafDataError:
        raise
    except RevisionNotFoundError as e:
        raise HubError(f"{action} {repo_id}: revision not found on {where} ({scrub(str(e))[:200]}); {after}") from e
    except RepositoryNotFoundError as e:
        raise HubError(
            f"{action} {repo_id}: repository not found on {where} (or private: set HF_TOKEN or run "
            f"`hf auth login`); {after}"
        ) from e
    except LocalEntryNotFoundError as e:  # before EntryNotFoundError, its base: the Hub did not answer
        raise HubError(f"{action} {repo_id}: {_no_answer(e, where)}; {after}") from e
    except EntryNotFoundError as e:
        raise HubError(f"{action} {repo_id}: a file is missing on {where} ({scrub(str(e))[:200]}); {after}") from e
    except HfHubHTTPError as e:
        status = getattr(getattr(e, "response", None), "status_code", None)
        if status in (401, 403):
            raise HubError(
                f"{action} {repo_id}: the Hub refused the credentials (HTTP {status}); set HF_TOKEN or run "
                f"`hf auth login` with a token that may write to {repo_id.split('/')[0]}; {after}"
            ) from e
        raise HubError(f"{action} {repo_id} failed: HTTP {status}: {scrub(str(e))[:300]}; {after}") from e
    except (OSError, RuntimeError, ValueError, ImportError) as e:
        cause = e.__cause__ or e.__context__
        detail = scrub(f"{type(e).__name__}: {e}" + (f" ({type(cause).__name__}: {cause})" if cause else ""))
        raise HubError(f"{action} {repo_id} failed: {detail[:300]}; {after}") from e
    except Exception as e:  # httpx transport errors (gaf's timeouts among them) and the like
        import httpx

        transport = isinstance(e, httpx.TransportError)
        if not transport and type(e).__module__.split(".")[0] not in ("httpcore", "urllib3", "requests", "h11"):
            raise
        raise HubError(
            f"{action} {repo_id} failed on {where}: {scrub(f'{type(e).__name__}: {e}')[:300]}; {after}"
        ) from e
