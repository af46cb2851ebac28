"""The algorithm's package carries real types: ``mypy --strict sb3_bdqn/bdqn`` reports no error, and the collaborators its
modules hand each other are typed (no ``Any``), with imports that make no circle."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "sb3_bdqn" / "bdqn"

#: Names of the collaborators that the algorithm's modules hand each other (a policy, a replay batch or buffer, an
#: optimizer, an ensemble, a path, ...): typed, not ``Any``
COLLABORATORS = {
    "boosting_stop",
    "buffer",
    "ensemble",
    "env",
    "model",
    "optimizer",
    "parameters",
    "path",
    "policy",
    "replay_buffer",
    "replay_data",
}
#: Where one stays ``Any``: the model (a BDQN) in the modules below ``bdqn.py`` that read its options and state, many
#: of them checked there before they can be trusted (also after ``load``); ``bdqn.py`` imports these modules, so a
#: type-only import of the model's class would close a circle
ANY_COLLABORATORS = {
    ("loaded_buffer.py", "model"),
    ("loaded_state.py", "model"),
    ("options.py", "model"),
}


def _any_annotated(tree: ast.Module) -> set[str]:
    """The names of the parameters, variables and attributes annotated ``Any`` (``*args`` and ``**kwargs`` left out)."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.arguments):
            for arg in (*node.posonlyargs, *node.args, *node.kwonlyargs):
                if isinstance(arg.annotation, ast.Name) and arg.annotation.id == "Any":
                    names.add(arg.arg)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.annotation, ast.Name) and node.annotation.id == "Any":
            target = node.target
            names.add(target.attr.lstrip("_") if isinstance(target, ast.Attribute) else ast.unparse(target))
    return names


def test_collaborators_are_not_any() -> None:
    found = {
        (path.name, name)
        for path in sorted(PACKAGE.glob("*.py"))
        for name in _any_annotated(ast.parse(path.read_text()))
        if name in COLLABORATORS
    }
    assert found == ANY_COLLABORATORS


def test_type_only_imports_make_no_circle() -> None:
    # the imports under TYPE_CHECKING (a module's collaborators from a module above it) count: none closes a circle
    graph = {}
    for path in (ROOT / "sb3_bdqn").rglob("*.py"):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        graph[module] = {
            node.module
            for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("sb3_bdqn") and node.module != module
        }

    def circle(module: str, stack: list[str]) -> list[str] | None:
        if module in stack:
            return stack[stack.index(module) :]
        return next((found for imported in graph.get(module, ()) if (found := circle(imported, [*stack, module]))), None)

    assert [found for module in graph if (found := circle(module, []))] == []
    # the steps name the policy they train, without importing its module at run time
    assert "sb3_bdqn.bdqn.policies" in graph["sb3_bdqn.bdqn.residual_step"]


@pytest.mark.slow
def test_bdqn_package_passes_mypy_strict(monkeypatch: pytest.MonkeyPatch) -> None:
    api = pytest.importorskip("mypy.api")
    # from the repository root: its pyproject.toml configures mypy, and the package's imports resolve to this checkout
    monkeypatch.chdir(ROOT)
    stdout, stderr, status = api.run(["--strict", "sb3_bdqn/bdqn"])
    errors = [line for line in stdout.splitlines() if ": error:" in line]
    assert errors == [], stdout
    assert status == 0, stdout + stderr
    assert stdout.startswith("Success: no issues found in "), stdout
