"""The package's import structure (issue 15, item 4): read from the source with ``ast``, so a
change that breaks a rule fails here, whatever it does at run time."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted([*ROOT.glob("vtol_aero/*.py"), *ROOT.glob("trim/*.py")])


def _module(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts)


def _imports(path: Path):
    """(absolute module, imported names) for every import in the file, at any depth."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = _module(path).rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                mod = f"{base}.{mod}" if mod else base
            yield mod, [a.name for a in node.names]


def test_the_sources_are_found():
    names = {_module(p) for p in SOURCES}
    assert {"vtol_aero.cli", "vtol_aero.demo", "trim.bridge", "trim.trim_point"} <= names


@pytest.mark.parametrize("path", SOURCES, ids=_module)
def test_no_private_name_is_imported_from_another_module(path):
    bad = [(mod, n) for mod, names in _imports(path) for n in names
           if (mod.startswith("vtol_aero") or mod.startswith("trim")) and n.startswith("_")
           and n != "__version__"]
    assert not bad, f"{_module(path)} imports private names {bad}; make them public or move them"


@pytest.mark.parametrize("path", SOURCES, ids=_module)
def test_the_command_line_is_imported_by_nothing_in_the_package(path):
    """cli.py sits on top: the library (the demo included) never imports it back."""
    if _module(path) == "vtol_aero.cli":
        return
    mods = set()
    for mod, names in _imports(path):
        mods.add(mod)
        mods.update(f"{mod}.{n}" for n in names)
    assert "vtol_aero.cli" not in mods


@pytest.mark.parametrize("path", SOURCES, ids=_module)
def test_casadi_is_imported_only_in_trim(path):
    uses = any(mod.split(".")[0] == "casadi" for mod, _ in _imports(path))
    assert not uses or _module(path).startswith("trim."), f"{_module(path)} imports casadi"
