"""The Hub token never leaves the process except in the Authorization header: not in what push writes
(card, gaf.json, every uploaded file), not in its output or log records, not in an error message, even
when the client's exception quotes it."""

from __future__ import annotations

import base64
import logging
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from hub_server import hub_environment

SENTINEL = "hf_sentinelTOKENmustNeverLeave42"
LEAKS = (SENTINEL.encode(), base64.b64encode(SENTINEL.encode()), SENTINEL[3:].encode())


@pytest.fixture()
def hub(tmp_path):
    with hub_environment(tmp_path / "cache", token=SENTINEL) as server:
        yield server


def _push(dataset: Path, repo_id: str, capsys, caplog) -> tuple[int, str]:
    from gaf.cli import main

    capsys.readouterr()
    caplog.clear()
    rc = main(["-v", "push", str(dataset), "--repo-id", repo_id])
    cap = capsys.readouterr()
    return rc, cap.out + cap.err + "\n".join(r.getMessage() for r in caplog.records)


def test_push_writes_the_token_nowhere(tiny_png_dataset: Path, hub, capsys, caplog) -> None:
    caplog.set_level(logging.DEBUG)
    rc, said = _push(tiny_png_dataset, "tester/tokens", capsys, caplog)
    assert rc == 0, said
    remote = hub.files("dataset", "tester/tokens")
    assert {"README.md", "meta/gaf.json", "meta/info.json"} <= set(remote)
    for name, data in remote.items():
        assert not any(leak in data for leak in LEAKS), name
    assert not any(leak.decode() in said for leak in LEAKS)
    assert any(authed for method, _, authed in hub.requests if method == "POST")  # it was sent, as a header
    for path in tiny_png_dataset.rglob("*"):  # nor was it written into the local dataset
        assert not path.is_file() or SENTINEL.encode() not in path.read_bytes(), path


@pytest.mark.parametrize("error", ["http", "runtime"])
def test_an_error_quoting_the_token_is_scrubbed(tiny_png_dataset: Path, hub, monkeypatch, capsys, caplog, error):
    """A client exception that echoes the request's Authorization header reaches the user without it."""
    import httpx
    from huggingface_hub import HfApi
    from huggingface_hub.errors import HfHubHTTPError

    def leaky_commit(self, *args, **kwargs):
        quoted = f"request headers {{'authorization': 'Bearer {SENTINEL}'}} token={SENTINEL}"
        if error == "http":
            response = httpx.Response(500, request=httpx.Request("POST", hub.url + "/api/datasets/x/commit/main"))
            raise HfHubHTTPError(f"500 Server Error: {quoted}", response=response)
        raise RuntimeError(quoted)

    monkeypatch.setattr(HfApi, "create_commit", leaky_commit)
    caplog.set_level(logging.DEBUG)
    rc, said = _push(tiny_png_dataset, "tester/leaky", capsys, caplog)
    lines = [ln for ln in said.splitlines() if ln.startswith("gafdata") and "error:" in ln]
    assert rc == 1 and len(lines) == 1, said
    assert "tester/leaky" in lines[0] and ("***" in lines[0] or "hf_***" in lines[0]), lines[0]
    assert not any(leak.decode() in said for leak in LEAKS), said
