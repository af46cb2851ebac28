"""The documentation builds nitpicky (every reference resolves, ``sphinx -n -W``) and documents every public name."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import sb3_bdqn

REPO = Path(__file__).resolve().parent.parent


def test_conf_ignores_only_listed_names() -> None:
    # No blanket suppression: nitpicky, no suppress_warnings, no regular expressions of ignored names
    tree = ast.parse((REPO / "docs" / "conf.py").read_text())
    assigned = {target.id: node.value for node in tree.body if isinstance(node, ast.Assign) for target in node.targets}
    assert ast.literal_eval(assigned["nitpicky"]) is True
    assert "suppress_warnings" not in assigned and "nitpick_ignore_regex" not in assigned


@pytest.mark.slow
def test_docs_build_nitpicky(tmp_path: Path) -> None:
    out = tmp_path / "html"
    command = [sys.executable, "-m", "sphinx", "-n", "-W", "--keep-going", "-q", "-b", "html", "docs", str(out)]
    result = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-5000:]
    from sphinx.util.inventory import InventoryFile

    with open(out / "objects.inv", "rb") as file:
        inventory = InventoryFile.load(file, "", lambda base, uri: uri)
    documented = {name for entries in inventory.values() for name in entries}
    missing = [name for name in sb3_bdqn.__all__ if name != "__version__" and f"sb3_bdqn.{name}" not in documented]
    assert not missing, f"public names without an API entry: {missing}"
    for name in ("sb3_bdqn.common.sum_tree.SumTree", "sb3_bdqn.envs.MinAtarImage", "sb3_bdqn.extras.require_extra"):
        assert name in documented
