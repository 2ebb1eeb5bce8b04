"""No project source runs code from its inputs: calls that unpickle, eval or spawn a shell are refused
unless the allow-list below names the call and why it is safe.

The scan reads the syntax tree (not the text), so ``model.eval()`` is no ``eval(`` and a call split over
lines is still found. Covered: ``torch.load`` without a literal ``weights_only=True``; ``pickle`` /
``dill`` / ``cloudpickle`` / ``marshal`` / ``shelve`` loads; ``yaml.load`` without a safe loader and
``yaml.unsafe_load`` / ``full_load``; ``numpy.load(allow_pickle=True)``; ``pandas.read_pickle``; the
builtins ``eval``, ``exec``, ``compile`` and ``__import__``; ``os.system`` / ``os.popen``; any call
with ``shell=True``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCANNED = ("gafdata", "gafmodel", "converters", "plugins", "scripts")

#: (path relative to the repo, the call as the scan names it) -> why that use is safe.
ALLOWED: dict[tuple[str, str], str] = {
    ("gafmodel/mast3r.py", "torch.load(weights_only=False)"): (
        "read_checkpoint uses it only when its caller passes allow_pickle_code_execution=True, a flag that "
        "names the risk; the default path is torch.load(weights_only=True)"
    ),
}

_SAFE_YAML_LOADERS = {"SafeLoader", "CSafeLoader", "BaseLoader", "CBaseLoader"}
_PICKLE_MODULES = {"pickle", "_pickle", "cPickle", "dill", "cloudpickle", "marshal", "shelve", "joblib"}


def _dotted(node: ast.AST) -> str:
    """``a.b.c`` for a Name/Attribute chain, else ""."""
    parts: list[str] = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
        return ".".join(reversed(parts))
    return ""


def _kw(call: ast.Call, name: str) -> ast.expr | None:
    return next((k.value for k in call.keywords if k.arg == name), None)


def _is_true(node: ast.expr | None) -> bool:
    return isinstance(node, ast.Constant) and node.value is True


def _unsafe(call: ast.Call) -> str | None:
    """How the scan names ``call`` when it may run code from its input, else None."""
    name = _dotted(call.func)
    last = name.rsplit(".", 1)[-1]
    if _is_true(_kw(call, "shell")):
        return f"{name or '<call>'}(shell=True)"
    if name in ("eval", "exec", "compile", "__import__", "builtins.eval", "builtins.exec"):
        return f"{name}()"
    if name in ("os.system", "os.popen"):
        return f"{name}()"
    if last == "load" and name.split(".")[0] == "torch":
        return None if _is_true(_kw(call, "weights_only")) else "torch.load(weights_only=False)"
    if name.split(".")[0] in _PICKLE_MODULES and last in ("load", "loads", "open", "Unpickler"):
        return f"{name}()"
    if name.split(".")[0] == "yaml":
        if last in ("unsafe_load", "full_load", "unsafe_load_all", "full_load_all"):
            return f"{name}()"
        if last in ("load", "load_all"):
            loader = _kw(call, "Loader") or (call.args[1] if len(call.args) > 1 else None)
            if loader is None or _dotted(loader).rsplit(".", 1)[-1] not in _SAFE_YAML_LOADERS:
                return f"{name}(unsafe Loader)"
    if name.split(".")[0] in ("np", "numpy") and last == "load" and _is_true(_kw(call, "allow_pickle")):
        return "numpy.load(allow_pickle=True)"
    if last == "read_pickle":
        return f"{name}()"
    return None


def scan(root: Path = REPO) -> dict[tuple[str, str], list[int]]:
    """Every unsafe call in the scanned folders: (file, call) -> line numbers."""
    found: dict[tuple[str, str], list[int]] = {}
    for folder in SCANNED:
        for path in sorted((root / folder).rglob("*.py")):
            if any(part.startswith(".") or part == "__pycache__" for part in path.relative_to(root).parts):
                continue
            tree = ast.parse(path.read_text(), filename=str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.Call) and (what := _unsafe(node)):
                    found.setdefault((path.relative_to(root).as_posix(), what), []).append(node.lineno)
    return found


def test_no_unsafe_call_outside_the_allow_list() -> None:
    found = scan()
    unexpected = {f"{f}:{lines[0]}: {what}" for (f, what), lines in found.items() if (f, what) not in ALLOWED}
    assert not unexpected, (
        f"calls that may run code from their input: {sorted(unexpected)}; make them safe "
        "(weights_only=True, yaml.safe_load, no shell) or add them to ALLOWED with the reason they are safe"
    )
    stale = set(ALLOWED) - set(found)
    assert not stale, f"ALLOWED names calls that are gone: {sorted(stale)}; remove them"


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("torch.load(p)", "torch.load(weights_only=False)"),
        ("torch.load(p, weights_only=flag)", "torch.load(weights_only=False)"),
        ("torch.load(p, map_location='cpu', weights_only=True)", None),
        ("pickle.loads(b)", "pickle.loads()"),
        ("yaml.load(s)", "yaml.load(unsafe Loader)"),
        ("yaml.load(s, Loader=yaml.Loader)", "yaml.load(unsafe Loader)"),
        ("yaml.load(s, Loader=yaml.SafeLoader)", None),
        ("yaml.safe_load(s)", None),
        ("eval('1')", "eval()"),
        ("exec(code)", "exec()"),
        ("model.eval()", None),
        ("subprocess.run(cmd, shell=True)", "subprocess.run(shell=True)"),
        ("subprocess.run(cmd, check=False)", None),
        ("os.system('ls')", "os.system()"),
        ("np.load(f, allow_pickle=True)", "numpy.load(allow_pickle=True)"),
    ],
)
def test_the_scan_recognises_each_pattern(source: str, expected: str | None) -> None:
    call = ast.parse(source, mode="eval").body
    assert isinstance(call, ast.Call)
    assert _unsafe(call) == expected
