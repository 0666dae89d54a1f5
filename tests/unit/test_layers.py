"""The package's layers: every import of every module, read from its source, runs downwards.

Floors, lowest first: errors/atomic/config; transport; sim; learning; runtime; evaluation;
deploy; benchmarks; commands; cli. An import may go to its own floor or any lower one. The
issue's three rules are the heart of it: sim imports none of learning, runtime, evaluation and
deploy; learning imports none of runtime, evaluation and deploy; transport imports none of them.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "dclpp_dist"
FLOORS = {
    "errors": 0,
    "atomic": 0,
    "config": 0,
    "provenance": 0,
    "__init__": 0,
    "transport": 1,
    "sim": 2,
    "learning": 3,
    "runtime": 4,
    "evaluation": 5,
    "deploy": 6,
    "benchmarks": 7,
    "cli_util": 7,
    "commands": 8,
    "cli": 9,
    "__main__": 10,
}
FORBIDDEN = {
    "sim": {"learning", "runtime", "evaluation", "deploy"},
    "learning": {"runtime", "evaluation", "deploy"},
    "transport": {"sim", "learning", "runtime", "evaluation", "deploy"},
}


def layer_of(module: str) -> str:
    """'dclpp_dist.sim.env' -> 'sim'; 'dclpp_dist.config' -> 'config'; 'dclpp_dist' -> '__init__'."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, imported dclpp_dist module or name) of every import statement in `path`, lazy
    imports inside functions included."""
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "dclpp_dist":
                out += [(node.lineno, f"dclpp_dist.{a.name}") for a in node.names]
            elif node.module.startswith("dclpp_dist."):
                out.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.startswith("dclpp_dist")]
    return out


def modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        yield ".".join(rel.parts).removesuffix(".__init__"), path


def upward_imports() -> list[str]:
    bad = []
    for module, path in modules():
        here = layer_of(module)
        for line, target in imports_of(path):
            there = layer_of(target)
            if there == "__version__":
                there = "__init__"
            if there not in FLOORS:
                bad.append(f"{path.name}:{line} imports {target}, which is on no floor")
            elif there in FORBIDDEN.get(here, ()) or FLOORS[there] > FLOORS[here]:
                bad.append(f"{module}:{line} ({here}) imports {target} ({there})")
    return bad


def test_every_module_sits_on_a_known_floor():
    assert {layer_of(m) for m, _ in modules()} <= set(FLOORS)


def test_no_import_runs_against_the_layers():
    assert upward_imports() == []


@pytest.mark.parametrize(
    "source, target",
    [("sim", "learning"), ("learning", "runtime"), ("transport", "sim"), ("runtime", "evaluation")],
)
def test_the_checker_sees_an_upward_import(tmp_path, monkeypatch, source, target):
    # The rule above must be able to fail: plant an upward import in a copy of one floor.
    copy = tmp_path / "dclpp_dist"
    (copy / source).mkdir(parents=True)
    (copy / source / "bad.py").write_text(f"def f():\n    from dclpp_dist.{target}.x import y\n")
    monkeypatch.setattr(__import__(__name__, fromlist=["PACKAGE"]), "PACKAGE", copy)
    assert upward_imports() == [
        f"dclpp_dist.{source}.bad:2 ({source}) imports dclpp_dist.{target}.x ({target})"
    ]


def private_imports(roots: list[Path]) -> list[str]:
    """`from dclpp_dist... import _name` in any file below `roots` (tests, scripts)."""
    found = []
    for root in roots:
        for path in sorted(root.rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                    "dclpp_dist"
                ):
                    found += [
                        f"{path.relative_to(root.parent)}: {node.module}.{a.name}"
                        for a in node.names
                        if a.name.startswith("_") and not a.name.startswith("__")
                    ]
    return found


def test_nothing_outside_the_package_imports_a_private_name(tmp_path):
    repo = PACKAGE.parent
    assert private_imports([repo / "tests", repo / "launch"]) == []
    # ... and the check sees one:
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "x.py").write_text("from dclpp_dist.config import _coerce, load_config\n")
    assert private_imports([tmp_path / "t"]) == ["t/x.py: dclpp_dist.config._coerce"]
