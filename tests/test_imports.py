"""The public API is the one its own code uses: no module outside tests/ imports another package's private
(underscore) module or name, and each public namespace exports every public name of the private module
behind it. Parsed with `ast`, nothing imported but the namespaces."""

from __future__ import annotations

import ast
import importlib
import json
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
WALKED = ("training", "benchmarks", "notebooks", "scripts", "examples", "llt_jax", "kinematics")
OURS = ("llt_jax", "kinematics", "training")

# The one file allowed to import another package's private module, and why.
ALLOWED = {
    # This benchmark patches the model's internals (`_model.Block.__call__`) to time latency ideas.
    "benchmarks/model_ideas.py",
}


def _package(parts: tuple[str, ...]) -> str:
    """The package a module belongs to: `llt_jax`, `kinematics`, or a stage of `training` (`training.sim`)."""
    if parts[0] == "training" and len(parts) > 1:
        return f"training.{parts[1]}"
    return parts[0]


def _own_package(rel: pathlib.Path) -> str:
    parts = rel.with_suffix("").parts
    return _package(parts) if parts[0] in OURS else parts[0]


def _private_uses(tree: ast.AST, own: str) -> list[str]:
    """`module[:name]` of each reference to another package's underscore module or name in `tree`."""
    found = []

    def check(dotted: str, names: tuple[str, ...] = (), line: int = 0) -> None:
        parts = tuple(dotted.split("."))
        if parts[0] not in OURS or _package(parts) == own:
            return
        private = [p for p in parts if p.startswith("_")] + [n for n in names if n.startswith("_")]
        if private:
            found.append(f"line {line}: {dotted} ({', '.join(private)})")

    inner = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Attribute)}  # checked with the outer
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            check(node.module, tuple(a.name for a in node.names), node.lineno)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                check(alias.name, line=node.lineno)
        elif (
            isinstance(node, ast.Attribute) and id(node) not in inner
        ):  # llt_jax._imu.imu_frames without an import of it
            chain, value = [node.attr], node.value
            while isinstance(value, ast.Attribute):
                chain.append(value.attr)
                value = value.value
            if isinstance(value, ast.Name) and value.id in OURS:
                check(".".join([value.id, *reversed(chain)]), line=node.lineno)
    return found


def _sources() -> list[tuple[str, str]]:
    out = []
    for top in WALKED:
        for path in sorted((ROOT / top).rglob("*.py")):
            out.append((path.relative_to(ROOT).as_posix(), path.read_text()))
        for path in sorted((ROOT / top).rglob("*.ipynb")):
            cells = json.loads(path.read_text())["cells"]
            code = "\n".join(
                "".join(line for line in c["source"] if not line.lstrip().startswith(("%", "!")))
                for c in cells
                if c["cell_type"] == "code"
            )
            out.append((path.relative_to(ROOT).as_posix(), code))
    return out


def _allowed(rel: str) -> bool:
    return any(rel == a or (a.endswith("/") and rel.startswith(a)) for a in ALLOWED)


def test_no_module_imports_another_packages_private_module():
    bad = {}
    for rel, text in _sources():
        if _allowed(rel):
            continue
        uses = _private_uses(ast.parse(text, rel), _own_package(pathlib.Path(rel)))
        if uses:
            bad[rel] = uses
    assert not bad, f"imports of another package's private module (make the name public): {bad}"


def test_the_scan_sees_private_imports():
    """The rule's own check: each form of a private reference is caught, a package's own is not."""
    cases = {
        "from llt_jax._camera import project": 1,
        "from llt_jax import _imu": 1,
        "import kinematics._atomic": 1,
        "from kinematics._skeleton import HIP_DROP": 1,
        "from kinematics import _x": 1,
        "import llt_jax\ny = llt_jax._imu.imu_frames": 1,
        "from llt_jax.camera import project": 0,
        "from training.sim._x import y": 0,  # the same package as the file below
        "from numpy._core import x": 0,
    }
    for code, n in cases.items():
        assert len(_private_uses(ast.parse(code), "training.sim")) == n, code


def test_allow_list_names_files_that_exist():
    """Each allowed file or folder exists, so the list is emptied as the moves land."""
    sources = dict(_sources())
    for entry in ALLOWED:
        assert any(rel == entry or (entry.endswith("/") and rel.startswith(entry)) for rel in sources), (
            f"{entry} is in ALLOWED but no such file: take it off"
        )


@pytest.mark.parametrize(
    ("public", "private"),
    [
        ("kinematics.geometry", "kinematics._geometry"),
        ("llt_jax.camera", "llt_jax._camera"),
        ("llt_jax.markers", "llt_jax._markers"),
        ("llt_jax.metrics", "llt_jax._metrics"),
    ],
)
def test_public_namespace_exports_every_public_name(public, private):
    """Every public function, class and constant defined in the private module is in its namespace."""
    module = importlib.import_module(private)
    tree = ast.parse(pathlib.Path(module.__file__).read_text())
    defined = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.ClassDef):
            defined.add(node.name)
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                for n in ast.walk(t):
                    if isinstance(n, ast.Name):
                        defined.add(n.id)
    defined = {n for n in defined if not n.startswith("_")}
    missing = defined - set(dir(importlib.import_module(public)))
    assert not missing, f"{public} lacks {sorted(missing)} of {private}"
