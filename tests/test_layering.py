"""The package layering of DESIGN.md, enforced on the source's import statements."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = {"edm", "prediction", "mpc", "service", "bench"}
ALLOWED = {
    "edm": set(),
    "prediction": set(),
    "mpc": {"edm", "prediction"},
    "service": {"edm", "prediction", "mpc"},
    "bench": {"edm", "prediction", "mpc", "service"},
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.split(".")[0])
    return found & PROJECT


@pytest.mark.parametrize("package", sorted(PROJECT))
def test_package_imports_only_what_it_may(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"{package}/ has no modules"
    for path in files:
        forbidden = _imports(path) - ALLOWED[package] - {package}
        assert not forbidden, f"{path.relative_to(ROOT)} imports {sorted(forbidden)}"


def test_mpc_uses_only_types_of_prediction():
    for path in sorted((ROOT / "mpc").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.ImportFrom)
                and node.module
                and node.module.startswith("prediction")
            ):
                assert node.module in {"prediction", "prediction.types"}, path
                if node.module == "prediction":
                    assert {a.name for a in node.names} <= {"PredictedCrowd"}, path


def test_nothing_outside_bench_imports_bench():
    for package in PROJECT - {"bench"}:
        for path in sorted((ROOT / package).rglob("*.py")):
            assert "bench" not in _imports(path), path


def test_no_runtime_path_into_shared():
    for package in PROJECT | {"sinav_data"}:
        for path in sorted((ROOT / package).rglob("*.py")):
            assert "../shared" not in path.read_text(), path
