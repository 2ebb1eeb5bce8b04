"""A small in-memory Hugging Face Hub for tests, spoken to over HTTP by the real ``huggingface_hub`` client.

It implements the part of the Hub API that uploads and downloads of datasets and models use with the
installed client (``huggingface_hub`` 1.x, Xet disabled with ``HF_HUB_DISABLE_XET=1``):

- ``POST /api/repos/create``; ``GET /api/{type}s/{repo}[/revision/{rev}]`` (repo info);
- ``POST /api/{type}s/{repo}/preupload/{rev}``; ``POST /{prefix}{repo}.git/info/lfs/objects/batch`` and
  ``PUT /_lfs/{oid}`` (basic LFS transfer); ``POST /api/{type}s/{repo}/commit/{rev}`` (NDJSON);
- ``POST /api/{type}s/{repo}/branch/{name}``, ``GET .../refs``, ``POST .../tag/{rev}``,
  ``DELETE .../tag/{tag}``;
- ``GET /api/{type}s/{repo}/tree/{rev}[/{path}]``, ``POST /api/{type}s/{repo}/paths-info/{rev}``;
- ``HEAD``/``GET /{prefix}{repo}/resolve/{rev}/{path}`` (with ``Range``);
- ``POST /api/validate-yaml``, ``GET /api/whoami-v2``, ``GET /api/agent-harnesses`` (empty).

Every commit is atomic: it applies all its operations or none. :meth:`HubServer.fail` makes the next
matching request fail halfway (the server reads part of the body, then drops the connection), to test
interrupted pushes; :meth:`HubServer.stall` makes requests hang and :meth:`HubServer.answer` makes them
get an HTTP error status. Writes need ``Authorization: Bearer <token>`` when the server has a token; requests
are recorded (method, path, whether a token came) in :attr:`HubServer.requests`, never the token itself.

Use it as a context manager::

    with HubServer(token="hf_test") as hub:
        os.environ["HF_ENDPOINT"] = hub.url   # or patch huggingface_hub.constants (see tests/test_hub.py)
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import json
import re
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, unquote, urlsplit

import pytest

REPO_TYPES = ("model", "dataset", "space")
URL_PREFIX = {"model": "", "dataset": "datasets/", "space": "spaces/"}
#: Paths the server stores as LFS objects (everything else is a regular git blob), like the Hub's
#: default ``.gitattributes``: binary formats and anything above 10 MB.
LFS_SUFFIXES = (".parquet", ".mp4", ".png", ".jpg", ".safetensors", ".bin", ".pt", ".arrow", ".npz", ".npy")
LFS_MIN_SIZE = 10 * 1024 * 1024


def git_blob_sha1(data: bytes) -> str:
    """The git object id of a blob with ``data``."""
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def lfs_pointer(oid: str, size: int) -> bytes:
    """The git-lfs pointer file that stands in the git tree for an LFS object."""
    return f"version https://git-lfs.github.com/spec/v1\noid sha256:{oid}\nsize {size}\n".encode()


@dataclass
class FileEntry:
    """A file of a commit: regular (``content``) or LFS (``lfs_oid`` into the server's object store)."""

    size: int
    blob_id: str
    content: bytes | None = None
    lfs_oid: str | None = None


@dataclass
class Commit:
    oid: str
    parent: str | None
    message: str
    files: dict[str, FileEntry]
    date: float = field(default_factory=time.time)


@dataclass
class Repo:
    repo_type: str
    repo_id: str
    private: bool
    commits: dict[str, Commit] = field(default_factory=dict)
    branches: dict[str, str] = field(default_factory=dict)
    tags: dict[str, str] = field(default_factory=dict)

    def resolve(self, revision: str) -> Commit | None:
        rev = unquote(revision)
        for table in (self.branches, self.tags):
            if rev in table:
                return self.commits[table[rev]]
        for prefix, table in (("refs/heads/", self.branches), ("refs/tags/", self.tags)):
            if rev.startswith(prefix) and rev[len(prefix) :] in table:
                return self.commits[table[rev[len(prefix) :]]]
        if rev in self.commits:
            return self.commits[rev]
        return None


@dataclass
class _Failure:
    method: str
    pattern: re.Pattern[str]
    times: int


class _Dropped(Exception):
    """Raised inside a handler to drop the connection without answering."""


class HubServer:
    """An in-memory Hub on ``127.0.0.1`` and a free port; ``url`` is its endpoint."""

    def __init__(self, token: str | None = None, user: str = "tester") -> None:
        self.token = token
        self.user = user
        self.repos: dict[tuple[str, str], Repo] = {}
        self.lfs: dict[str, bytes] = {}
        self.requests: list[tuple[str, str, bool]] = []
        self._failures: list[_Failure] = []
        self._stalls: list[tuple[str, re.Pattern[str], float]] = []
        self._answers: list[tuple[str, re.Pattern[str], int]] = []
        self._released = threading.Event()  # set on stop: stalled handlers return
        self._lock = threading.RLock()
        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), _make_handler(self))
        self._httpd.daemon_threads = True
        self._thread: threading.Thread | None = None

    # ── lifecycle ───────────────────────────────────────────────────────
    @property
    def url(self) -> str:
        host, port = self._httpd.server_address[:2]
        return f"http://{host}:{port}"

    def start(self) -> HubServer:
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="hub-server", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._released.set()
        self._httpd.shutdown()
        self._httpd.server_close()

    def __enter__(self) -> HubServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ── test controls ───────────────────────────────────────────────────
    def fail(self, method: str, path_regex: str, times: int = 1) -> None:
        """Make the next ``times`` requests ``method`` whose path matches ``path_regex`` fail halfway:
        the server reads half of the request body, then closes the connection without an answer."""
        with self._lock:
            self._failures.append(_Failure(method.upper(), re.compile(path_regex), times))

    def stall(self, method: str, path_regex: str, seconds: float) -> None:
        """Make every request ``method`` whose path matches ``path_regex`` hang for ``seconds`` (or until
        the server stops) before it is read or answered: a Hub that accepts and then goes silent."""
        with self._lock:
            self._stalls.append((method.upper(), re.compile(path_regex), float(seconds)))

    def answer(self, method: str, path_regex: str, status: int) -> None:
        """Make every request ``method`` whose path matches ``path_regex`` get an error ``status`` (a
        Hub with a server error: 500, 503) instead of its answer."""
        with self._lock:
            self._answers.append((method.upper(), re.compile(path_regex), int(status)))

    def _answer_for(self, method: str, path: str) -> int | None:
        with self._lock:
            return next((code for m, pat, code in self._answers if m == method and pat.search(path)), None)

    def _stall_for(self, method: str, path: str) -> float:
        with self._lock:
            return max((s for m, pat, s in self._stalls if m == method and pat.search(path)), default=0.0)

    def _should_fail(self, method: str, path: str) -> bool:
        with self._lock:
            for f in self._failures:
                if f.times > 0 and f.method == method and f.pattern.search(path):
                    f.times -= 1
                    return True
        return False

    def files(self, repo_type: str, repo_id: str, revision: str = "main") -> dict[str, bytes]:
        """Contents of every file of a repo at ``revision``."""
        repo = self.repos[(repo_type, repo_id)]
        commit = repo.resolve(revision)
        assert commit is not None, revision
        return {p: self._content(e) for p, e in commit.files.items()}

    # ── model ───────────────────────────────────────────────────────────
    def _content(self, entry: FileEntry) -> bytes:
        if entry.content is not None:
            return entry.content
        assert entry.lfs_oid is not None
        return self.lfs[entry.lfs_oid]

    def _new_commit(
        self, repo: Repo, parent: Commit | None, message: str, files: dict[str, FileEntry]
    ) -> Commit:
        parent_oid = parent.oid if parent else ""
        seed = f"{repo.repo_id}\0{parent_oid}\0{message}\0{time.time_ns()}\0{len(repo.commits)}"
        for path in sorted(files):
            seed += f"\0{path}\0{files[path].blob_id}"
        commit = Commit(
            hashlib.sha1(seed.encode()).hexdigest(), parent.oid if parent else None, message, files
        )
        repo.commits[commit.oid] = commit
        return commit


def _make_handler(hub: HubServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, format: str, *args: Any) -> None:  # quiet
            pass

        # ── plumbing ───────────────────────────────────────────────────
        def _body(self, fail: bool) -> bytes:
            length = int(self.headers.get("Content-Length") or 0)
            chunked = "chunked" in (self.headers.get("Transfer-Encoding") or "").lower()
            if fail:
                # Read about half of what the client sends, then hang up without an answer.
                if chunked:
                    self.rfile.readline()
                else:
                    self.rfile.read(max(1, length // 2))
                raise _Dropped
            if chunked:
                out = b""
                while True:
                    size = int(self.rfile.readline().strip().split(b";")[0], 16)
                    if size == 0:
                        self.rfile.readline()
                        return out
                    out += self.rfile.read(size)
                    self.rfile.readline()
            return self.rfile.read(length) if length else b""

        def _send(
            self,
            status: int,
            body: bytes | dict | list | None = None,
            headers: dict[str, str] | None = None,
            head: bool = False,
        ) -> None:
            data = b""
            ctype = "application/json"
            if isinstance(body, (dict, list)):
                data = json.dumps(body).encode()
            elif isinstance(body, bytes):
                data = body
                ctype = "application/octet-stream"
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(data)))
            for k, v in (headers or {}).items():
                self.send_header(k, v)
            self.end_headers()
            if not head and self.command != "HEAD":  # a HEAD answer never has a body
                self.wfile.write(data)

        def _error(self, status: int, message: str, code: str | None = None) -> None:
            headers = {"X-Error-Message": message}
            if code:
                headers["X-Error-Code"] = code
            self._send(status, {"error": message}, headers)

        def _authorised(self) -> bool:
            if hub.token is None:
                return True
            return self.headers.get("Authorization") == f"Bearer {hub.token}"

        def _dispatch(self, method: str) -> None:
            split = urlsplit(self.path)
            path, query = unquote(split.path), parse_qs(split.query)
            with hub._lock:
                hub.requests.append((method, path, bool(self.headers.get("Authorization"))))
            stall = hub._stall_for(method, path)
            if stall and hub._released.wait(stall):
                self.close_connection = True
                return
            status = hub._answer_for(method, path)
            if status is not None:
                if method in ("POST", "PUT", "DELETE"):
                    self._body(False)
                self._error(status, f"injected server error {status}")
                return
            fail = hub._should_fail(method, path)
            try:
                body = self._body(fail) if method in ("POST", "PUT", "DELETE") else b""
                self._route(method, split.path, path, query, body)
            except _Dropped:
                self.close_connection = True
                with contextlib.suppress(OSError):
                    self.connection.shutdown(2)
            except (BrokenPipeError, ConnectionResetError):
                self.close_connection = True

        def do_GET(self) -> None:
            self._dispatch("GET")

        def do_HEAD(self) -> None:
            self._dispatch("HEAD")

        def do_POST(self) -> None:
            self._dispatch("POST")

        def do_PUT(self) -> None:
            self._dispatch("PUT")

        def do_DELETE(self) -> None:
            self._dispatch("DELETE")

        # ── routing ────────────────────────────────────────────────────
        def _repo(self, repo_type: str, repo_id: str, write: bool = False) -> Repo | None:
            repo = hub.repos.get((repo_type, repo_id))
            if repo is None or (repo.private and not self._authorised()):
                self._error(404, f"Repository Not Found for url: {self.path}.", "RepoNotFound")
                return None
            if write and not self._authorised():
                self._error(401, "Invalid credentials in Authorization header")
                return None
            return repo

        def _route(self, method: str, raw_path: str, path: str, query: dict, body: bytes) -> None:
            if path == "/api/whoami-v2" and method == "GET":
                if hub.token is not None and not self._authorised():
                    return self._error(401, "Invalid user token.")
                return self._send(200, {"type": "user", "name": hub.user, "orgs": [], "auth": {}})
            if path == "/api/agent-harnesses" and method == "GET":  # user-agent registry: serve an empty one
                return self._send(200, {"standardEnvVars": [], "harnesses": {}})
            if path == "/api/validate-yaml" and method == "POST":
                return self._validate_yaml(body)
            if path == "/api/repos/create" and method == "POST":
                return self._create_repo(body)
            m = re.fullmatch(r"/api/(models|datasets|spaces)/([^/]+/[^/]+)(?:/(.*))?", path)
            if m:
                repo_type = m.group(1)[:-1]
                return self._api(method, raw_path, repo_type, m.group(2), m.group(3) or "", query, body)
            m = re.fullmatch(r"/(?:(datasets|spaces)/)?([^/]+/[^/]+?)\.git/info/lfs/objects/batch", path)
            if m and method == "POST":
                return self._lfs_batch(body)
            m = re.fullmatch(r"/_lfs/([0-9a-f]{64})", path)
            if m and method == "PUT":
                return self._lfs_put(m.group(1), body)
            m = re.fullmatch(r"/(?:(datasets|spaces)/)?([^/]+/[^/]+)/resolve/(.+)", raw_path.split("?")[0])
            if m and method in ("GET", "HEAD"):
                repo_type = (m.group(1) or "models")[:-1]
                return self._resolve(method, repo_type, unquote(m.group(2)), m.group(3))
            return self._error(404, f"{method} {path}: not implemented by the test Hub")

        def _validate_yaml(self, body: bytes) -> None:
            import yaml

            content = json.loads(body or b"{}").get("content", "")
            m = re.match(r"^---\n(.*?)\n---\n", content, re.S)
            if m:
                try:
                    meta = yaml.safe_load(m.group(1))
                except yaml.YAMLError as e:
                    return self._send(400, {"errors": [{"message": f"invalid YAML: {e}"}], "warnings": []})
                if meta is not None and not isinstance(meta, dict):
                    return self._send(
                        400, {"errors": [{"message": "metadata must be a mapping"}], "warnings": []}
                    )
            return self._send(200, {"errors": [], "warnings": []})

        def _create_repo(self, body: bytes) -> None:
            if not self._authorised():
                return self._error(401, "Invalid credentials in Authorization header")
            payload = json.loads(body or b"{}")
            repo_type = payload.get("type") or "model"
            name, org = payload["name"], payload.get("organization")
            repo_id = f"{org or hub.user}/{name}"
            url = f"{hub.url}/{URL_PREFIX[repo_type]}{repo_id}"
            with hub._lock:
                if (repo_type, repo_id) in hub.repos:
                    return self._send(409, {"error": "You already created this repo", "url": url})
                repo = Repo(
                    repo_type,
                    repo_id,
                    private=payload.get("visibility") == "private" or bool(payload.get("private")),
                )
                first = hub._new_commit(repo, None, "initial commit", {})
                repo.branches["main"] = first.oid
                hub.repos[(repo_type, repo_id)] = repo
            return self._send(200, {"url": url, "name": repo_id})

        def _api(
            self, method: str, raw: str, repo_type: str, repo_id: str, rest: str, query: dict, body: bytes
        ):
            write = method in ("POST", "PUT", "DELETE")
            repo = self._repo(repo_type, repo_id, write=write)
            if repo is None:
                return None
            parts = rest.split("/", 1) if rest else [""]
            verb, arg = parts[0], (parts[1] if len(parts) > 1 else "")
            # ``rest`` was unquoted: take the revision from the raw path so "refs%2Fpr%2F1" stays one part.
            raw_rest = raw.split(repo_id, 1)[1].lstrip("/") if repo_id in raw else rest
            raw_arg = raw_rest.split("/", 1)[1] if "/" in raw_rest else ""
            with hub._lock:
                if method == "GET" and verb in ("", "revision"):
                    return self._repo_info(repo, unquote(raw_arg.split("/")[0]) if verb else "main")
                if method == "POST" and verb == "preupload":
                    return self._preupload(repo, body)
                if method == "POST" and verb == "commit":
                    return self._commit(repo, unquote(raw_arg), body)
                if method == "POST" and verb == "branch":
                    return self._create_branch(repo, unquote(raw_arg), body)
                if method == "GET" and verb == "refs":
                    return self._refs(repo)
                if method == "POST" and verb == "tag":
                    return self._create_tag(repo, unquote(raw_arg), body)
                if method == "DELETE" and verb == "tag":
                    if unquote(raw_arg) not in repo.tags:
                        return self._error(404, f"Invalid rev id: {arg}", "RevisionNotFound")
                    del repo.tags[unquote(raw_arg)]
                    return self._send(200, {})
                if method == "GET" and verb == "tree":
                    rev, _, sub = raw_arg.partition("/")
                    return self._tree(repo, unquote(rev), unquote(sub), query)
                if method == "POST" and verb == "paths-info":
                    return self._paths_info(repo, unquote(raw_arg), body)
            return self._error(
                404, f"{method} /api/{repo_type}s/{repo_id}/{rest}: not implemented by the test Hub"
            )

        def _commit_or_404(self, repo: Repo, revision: str) -> Commit | None:
            commit = repo.resolve(revision)
            if commit is None:
                self._error(404, f"Invalid rev id: {revision}", "RevisionNotFound")
            return commit

        def _repo_info(self, repo: Repo, revision: str) -> None:
            commit = self._commit_or_404(repo, revision)
            if commit is None:
                return
            siblings = [{"rfilename": p} for p in sorted(commit.files)]
            self._send(
                200,
                {
                    "id": repo.repo_id,
                    "author": repo.repo_id.split("/")[0],
                    "sha": commit.oid,
                    "private": repo.private,
                    "gated": False,
                    "disabled": False,
                    "siblings": siblings,
                    "tags": [],
                    "lastModified": time.strftime("%Y-%m-%dT%H:%M:%S.000Z", time.gmtime(commit.date)),
                },
            )

        def _preupload(self, repo: Repo, body: bytes) -> None:
            files = json.loads(body)["files"]
            out = []
            for f in files:
                lfs = f["path"].endswith(LFS_SUFFIXES) or int(f["size"]) >= LFS_MIN_SIZE
                out.append(
                    {"path": f["path"], "uploadMode": "lfs" if lfs else "regular", "shouldIgnore": False}
                )
            self._send(200, {"files": out, "commitOid": repo.branches.get("main")})

        def _lfs_batch(self, body: bytes) -> None:
            payload = json.loads(body)
            objects = []
            for obj in payload["objects"]:
                entry: dict[str, Any] = {"oid": obj["oid"], "size": obj["size"], "authenticated": True}
                if obj["oid"] not in hub.lfs:
                    entry["actions"] = {"upload": {"href": f"{hub.url}/_lfs/{obj['oid']}", "header": {}}}
                objects.append(entry)
            self._send(200, {"transfer": "basic", "objects": objects})

        def _lfs_put(self, oid: str, body: bytes) -> None:
            if hashlib.sha256(body).hexdigest() != oid:
                return self._error(400, "uploaded content does not match its sha256")
            with hub._lock:
                hub.lfs[oid] = body
            self._send(200, {}, {"ETag": f'"{oid}"'})

        def _commit(self, repo: Repo, revision: str, body: bytes) -> None:
            lines = [json.loads(line) for line in body.splitlines() if line.strip()]
            if not lines or lines[0].get("key") != "header":
                return self._error(400, "commit payload must start with a header line")
            header = lines[0]["value"]
            branch = revision
            if branch not in repo.branches:
                return self._error(404, f"Invalid rev id: {revision}", "RevisionNotFound")
            parent = repo.commits[repo.branches[branch]]
            if header.get("parentCommit") and header["parentCommit"] != parent.oid:
                return self._error(412, "A commit has happened since. Please refresh and try again.")
            files = dict(parent.files)
            for line in lines[1:]:
                key, value = line["key"], line["value"]
                if key == "file":
                    data = base64.b64decode(value["content"])
                    files[value["path"]] = FileEntry(len(data), git_blob_sha1(data), content=data)
                elif key == "lfsFile":
                    oid = value["oid"]
                    if oid not in hub.lfs:
                        return self._error(422, f"LFS object {oid} of {value['path']} was never uploaded")
                    size = len(hub.lfs[oid])
                    files[value["path"]] = FileEntry(size, git_blob_sha1(lfs_pointer(oid, size)), lfs_oid=oid)
                elif key == "deletedFile":
                    if files.pop(value["path"], None) is None:
                        return self._error(404, f"A file with this name doesn't exist: {value['path']}")
                elif key == "deletedFolder":
                    prefix = value["path"].rstrip("/") + "/"
                    for p in [p for p in files if p.startswith(prefix)]:
                        del files[p]
                else:
                    return self._error(400, f"unknown commit operation {key!r}")
            commit = hub._new_commit(repo, parent, header.get("summary", ""), files)
            repo.branches[branch] = commit.oid
            url = f"{hub.url}/{URL_PREFIX[repo.repo_type]}{repo.repo_id}/commit/{commit.oid}"
            self._send(
                200, {"success": True, "commitOid": commit.oid, "commitUrl": url, "pullRequestUrl": None}
            )

        def _create_branch(self, repo: Repo, branch: str, body: bytes) -> None:
            payload = json.loads(body or b"{}")
            if branch in repo.branches:
                return self._send(409, {"error": f"Reference already exists: refs/heads/{branch}"})
            start = repo.resolve(payload.get("startingPoint") or "main")
            if start is None:
                return self._error(404, f"Invalid rev id: {payload.get('startingPoint')}", "RevisionNotFound")
            repo.branches[branch] = start.oid
            self._send(200, {})

        def _refs(self, repo: Repo) -> None:
            def ref(kind: str, name: str, oid: str) -> dict:
                return {"name": name, "ref": f"refs/{kind}/{name}", "targetCommit": oid}

            self._send(
                200,
                {
                    "branches": [ref("heads", n, o) for n, o in repo.branches.items()],
                    "tags": [ref("tags", n, o) for n, o in repo.tags.items()],
                    "converts": [],
                },
            )

        def _create_tag(self, repo: Repo, revision: str, body: bytes) -> None:
            payload = json.loads(body or b"{}")
            commit = self._commit_or_404(repo, revision)
            if commit is None:
                return
            if payload["tag"] in repo.tags:
                return self._send(409, {"error": f"Tag {payload['tag']} already exists"})
            repo.tags[payload["tag"]] = commit.oid
            self._send(200, {})

        def _file_json(self, path: str, e: FileEntry) -> dict:
            d: dict[str, Any] = {"type": "file", "oid": e.blob_id, "size": e.size, "path": path}
            if e.lfs_oid is not None:
                d["lfs"] = {
                    "oid": e.lfs_oid,
                    "size": e.size,
                    "pointerSize": len(lfs_pointer(e.lfs_oid, e.size)),
                }
            return d

        def _tree(self, repo: Repo, revision: str, sub: str, query: dict) -> None:
            commit = self._commit_or_404(repo, revision)
            if commit is None:
                return
            recursive = query.get("recursive", ["false"])[0].lower() in ("1", "true")
            prefix = sub.strip("/") + "/" if sub.strip("/") else ""
            entries: list[dict] = []
            folders: set[str] = set()
            for path in sorted(commit.files):
                if not path.startswith(prefix):
                    continue
                rel = path[len(prefix) :]
                dirs = rel.split("/")[:-1]
                for i in range(1, len(dirs) + 1):
                    folder = prefix + "/".join(dirs[:i])
                    if (recursive or i == 1) and folder not in folders:
                        folders.add(folder)
                        entries.append({"type": "directory", "oid": "0" * 40, "size": 0, "path": folder})
                if recursive or not dirs:
                    entries.append(self._file_json(path, commit.files[path]))
            if prefix and not entries and sub.strip("/") not in commit.files:
                return self._error(404, f"{sub} does not exist on {revision}", "EntryNotFound")
            self._send(200, entries)

        def _paths_info(self, repo: Repo, revision: str, body: bytes) -> None:
            commit = self._commit_or_404(repo, revision)
            if commit is None:
                return
            ctype = self.headers.get("Content-Type", "")
            if "json" in ctype:
                paths = json.loads(body).get("paths", [])
            else:
                paths = parse_qs(body.decode()).get("paths", [])
            out = [self._file_json(p, commit.files[p]) for p in paths if p in commit.files]
            self._send(200, out)

        def _resolve(self, method: str, repo_type: str, repo_id: str, rest: str) -> None:
            repo = self._repo(repo_type, repo_id)
            if repo is None:
                return
            rev_raw, _, file_raw = rest.split("?")[0].partition("/")
            with hub._lock:
                commit = repo.resolve(unquote(rev_raw))
                if commit is None:
                    return self._error(404, f"Invalid rev id: {unquote(rev_raw)}", "RevisionNotFound")
                path = unquote(file_raw)
                entry = commit.files.get(path)
                if entry is None:
                    return self._error(404, f"Entry not found: {path}", "EntryNotFound")
                data = hub._content(entry)
            etag = entry.lfs_oid or entry.blob_id
            headers = {"X-Repo-Commit": commit.oid, "ETag": f'"{etag}"', "Accept-Ranges": "bytes"}
            if entry.lfs_oid is not None:
                headers["X-Linked-Etag"] = f'"{etag}"'
                headers["X-Linked-Size"] = str(entry.size)
            rng = self.headers.get("Range")
            status = 200
            if rng:
                m = re.fullmatch(r"bytes=(\d+)-(\d*)", rng.strip())
                if m:
                    start = int(m.group(1))
                    end = int(m.group(2)) if m.group(2) else len(data) - 1
                    headers["Content-Range"] = f"bytes {start}-{end}/{len(data)}"
                    data = data[start : end + 1]
                    status = 206
            self._send(status, data, headers, head=(method == "HEAD"))

    return Handler


@contextlib.contextmanager
def hub_environment(cache_dir: Path, token: str | None = "hf_gaftesttoken0123456789") -> Iterator[HubServer]:
    """Start a :class:`HubServer` and point this process's ``huggingface_hub`` (and LeRobot) at it.

    ``huggingface_hub`` reads ``HF_ENDPOINT`` / ``HF_HUB_DISABLE_XET`` / ``HF_HUB_CACHE`` once, when
    ``huggingface_hub.constants`` is imported, and every client call reads them back from that module
    (``HfApi()`` takes ``constants.ENDPOINT`` when it is built; downloads format
    ``constants.HUGGINGFACE_CO_URL_TEMPLATE``). So the variables are set in the environment (for
    subprocesses) and the module's attributes are patched for this process, including the default
    ``HfApi`` instance built at import. ``HfApi`` methods are not touched. Xet is disabled: this server
    speaks the LFS protocol only. The token goes in ``HF_TOKEN`` as users set it.
    """
    import huggingface_hub.hf_api as hf_api
    from huggingface_hub import constants

    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    with HubServer(token=token) as hub, pytest.MonkeyPatch.context() as mp:
        env = {
            "HF_ENDPOINT": hub.url,
            "HF_HUB_DISABLE_XET": "1",
            "HF_HOME": str(cache_dir / "hf_home"),
            "HF_HUB_CACHE": str(cache_dir / "hub"),
            "HF_LEROBOT_HOME": str(cache_dir / "lerobot"),
            "HF_HUB_DISABLE_PROGRESS_BARS": "1",
        }
        if token is not None:
            env["HF_TOKEN"] = token
        for k, v in env.items():
            mp.setenv(k, v)
        mp.delenv("HF_HUB_OFFLINE", raising=False)
        mp.setattr(constants, "ENDPOINT", hub.url)
        mp.setattr(
            constants, "HUGGINGFACE_CO_URL_TEMPLATE", hub.url + "/{repo_id}/resolve/{revision}/{filename}"
        )
        mp.setattr(constants, "HF_HUB_DISABLE_XET", True)
        mp.setattr(constants, "HF_HUB_OFFLINE", False)
        mp.setattr(constants, "HF_HUB_CACHE", str(cache_dir / "hub"))
        mp.setattr(constants, "HF_TOKEN_PATH", str(cache_dir / "hf_home" / "token"))
        mp.setattr(hf_api.api, "endpoint", hub.url)
        try:  # LeRobot keeps its cache roots as module constants too
            import lerobot.datasets.dataset_metadata as ldm
            import lerobot.datasets.lerobot_dataset as lds

            for mod in (ldm, lds):
                for name, sub in (("HF_LEROBOT_HOME", "lerobot"), ("HF_LEROBOT_HUB_CACHE", "lerobot/hub")):
                    if hasattr(mod, name):
                        mp.setattr(mod, name, cache_dir / sub)
        except ImportError:
            pass
        yield hub
