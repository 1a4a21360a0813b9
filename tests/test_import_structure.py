"""How the package imports: ``import sg_stereo`` is light, the configuration is a leaf, transformers learns
about the package when it needs to, and no module-level import circle exists among the package's modules."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "sg_stereo"

#: One fresh interpreter, step by step: what each import loads.
FRESH_PROCESS = r"""
import importlib, sys
import sg_stereo
assert "torch" not in sys.modules and "transformers" not in sys.modules, "import sg_stereo loaded torch/transformers"
importlib.reload(sg_stereo._transformers_hooks).install()  # a second copy of the hook module: one finder stays
assert sum(getattr(f, "sg_stereo_hook", False) for f in sys.meta_path) == 1
import sg_stereo.configuration_sg as c
c.SGConfig(backbone="igev")
networks = [m for m in sys.modules if m.startswith("sg_stereo.backbones") or m == "sg_stereo.modeling_sg"]
assert networks == [], f"SGConfig loaded {networks}"
assert c.SGConfig(backbone="igev").normalization == "0-255" and c.SGConfig(backbone="psmnet").min_input_size == 256
from transformers import AutoConfig, AutoModel
assert type(AutoConfig.for_model("sg-stereo", backbone="gwcnet-g")).__name__ == "SGConfig"
assert "sg_stereo.modeling_sg" in sys.modules, "importing AutoModel did not register SGStereoModel"
from transformers.models.auto.modeling_auto import MODEL_MAPPING
assert MODEL_MAPPING[c.SGConfig].__name__ == "SGStereoModel"
from transformers.pipelines import PIPELINE_REGISTRY
assert "stereo-matching" in PIPELINE_REGISTRY.get_supported_tasks()
import sg_stereo.sampling_gaussian as module_name
assert callable(sg_stereo.sampling_gaussian) and sg_stereo.sampling_gaussian.__module__ == "sg_stereo.sampling_gaussian"
assert sg_stereo.optimization.optimize_for_inference and sg_stereo.evaluation.evaluate  # submodules as attributes
print("ok")
"""


def test_imports_in_a_fresh_process():
    proc = subprocess.run([sys.executable, "-c", FRESH_PROCESS], capture_output=True, text=True, timeout=300,
                          cwd=REPO)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr[-3000:]


def test_public_names_resolve_lazily():
    import sg_stereo

    for name in sg_stereo.__all__:
        assert getattr(sg_stereo, name) is not None, name
    assert set(sg_stereo.__all__) <= set(dir(sg_stereo))
    from sg_stereo.sampling_gaussian import sampling_gaussian

    assert sg_stereo.sampling_gaussian is sampling_gaussian  # the function, not the submodule
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        sg_stereo.nope  # noqa: B018


# ------------------------------------------------------------------------------ the import graph


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def package_imports(toplevel_only: bool) -> dict[str, set[str]]:
    """module -> the sg_stereo modules it imports (only those run at import time with ``toplevel_only``:
    not inside functions, not under ``if TYPE_CHECKING``)."""
    modules = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}

    def visit(module: str, is_package: bool, body) -> None:
        for node in body:
            if toplevel_only and isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            if toplevel_only and isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                continue
            targets = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = resolve(module, is_package, node)
                targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
            for target in targets:
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != module:
                    graph[module].add(target)
            for field in ("body", "orelse", "finalbody", "handlers"):
                inner = getattr(node, field, None)
                if isinstance(inner, list) and not isinstance(node, (ast.Import, ast.ImportFrom)):
                    visit(module, is_package, inner)

    for module, path in modules.items():
        visit(module, path.name == "__init__.py", ast.parse(path.read_text()).body)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import circle as a list of modules, or ``[]``. A package's own ``__init__`` runs before its
    submodules, so an edge from a submodule to its parent package is part of the normal import order."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(node: str) -> list[str]:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if node.startswith(nxt + "."):  # a submodule importing its own package
                continue
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if not state.get(nxt):
                found = dfs(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return []

    for node in sorted(graph):
        if not state.get(node):
            found = dfs(node)
            if found:
                return found
    return []


@pytest.mark.parametrize("toplevel_only", [True, False], ids=["import-time", "with-function-local-imports"])
def test_no_import_circle(toplevel_only):
    """No circle among the package's modules, neither at import time nor counting the imports made inside
    functions (which would only hide one)."""
    cycle = find_cycle(package_imports(toplevel_only=toplevel_only))
    assert not cycle, " -> ".join(cycle)


def test_the_configuration_and_the_specs_import_no_network():
    graph = package_imports(toplevel_only=False)  # function-local imports too
    assert graph["sg_stereo.backbone_specs"] == set()
    assert graph["sg_stereo.configuration_sg"] == {"sg_stereo.backbone_specs"}


def test_the_cycle_finder_finds_a_planted_circle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"p": set(), "p.x": {"p"}, "p.y": {"p.x"}}) == []
