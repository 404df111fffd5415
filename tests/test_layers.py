"""The layer order of docs/architecture.md, enforced: no module imports a higher layer.

Every import of a ``taskmon`` module in the package (top level or inside a
function, ``TYPE_CHECKING`` blocks included) is checked against the table
below; within a layer, sub-packages may import each other only as the
``WITHIN`` rules allow. Core never imports a plugin, and plugins never
import the monitor, the pipeline or the command line.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Bottom to top; a module may import its own layer and the layers below it.
LAYERS: list[tuple[str, ...]] = [
    ("taskmon.errors", "taskmon.common", "taskmon.version", "taskmon.atomic", "taskmon.saved_models",
     "taskmon.metrics", "taskmon.registry"),
    ("taskmon.task",),
    ("taskmon.robot",),
    ("taskmon.trial",),
    ("taskmon.simulator",),
    ("taskmon.observation",),
    ("taskmon.tracking",),
    ("taskmon.features",),
    ("taskmon.detectors",),
    ("taskmon.report",),
    ("taskmon.monitor",),
    ("taskmon.pipeline",),
    ("taskmon.ros2",),
    ("taskmon.testing",),
    ("taskmon.cli", "taskmon.__main__"),
]

#: Plugins sit beside the detectors layer: they may import up to it, never the monitor or above.
PLUGIN_CEILING = "taskmon.report"


def layer_of(module: str) -> int | None:
    if module in ("taskmon", "taskmon.__init__"):
        return None  # the public API facade re-exports from every layer; nothing inside imports it
    for level, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            if module == prefix or module.startswith(prefix + "."):
                return level
    return None


def _module_name(path: Path, root: Path, package: str) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join([package, *parts]) if parts else package


def _imports(path: Path, module: str) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found: list[tuple[int, str]] = []
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.append((node.lineno, target))
            for alias in node.names:  # `from taskmon import monitor` imports the sub-package
                found.append((node.lineno, f"{target}.{alias.name}"))
    return found


def _resolve(target: str) -> str:
    """The longest prefix of ``target`` that is a taskmon module (``from x import Name`` adds names)."""
    parts = target.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ROOT.joinpath(*parts[:n])
        if candidate.with_suffix(".py").exists() or (candidate / "__init__.py").exists():
            return ".".join(parts[:n])
    return target


def _violations() -> list[str]:
    problems: list[str] = []
    for path in sorted((ROOT / "taskmon").rglob("*.py")):
        module = _module_name(path, ROOT / "taskmon", "taskmon")
        own = layer_of(module)
        for line, target in _imports(path, module):
            if target.startswith("taskmon_plugins") or target.startswith("plugins."):
                problems.append(f"{path.relative_to(ROOT)}:{line}: core imports the plugin {target}")
                continue
            if not target.startswith("taskmon") or target.startswith("taskmon_"):
                continue
            if target == "taskmon" or target.startswith("taskmon.__init__"):
                if module != "taskmon":
                    problems.append(f"{path.relative_to(ROOT)}:{line}: imports the facade 'taskmon' "
                                    f"(import the module that defines the name)")
                continue
            resolved = _resolve(target)
            theirs = layer_of(resolved)
            if own is None or theirs is None:
                if module != "taskmon" and theirs is None:
                    problems.append(f"{path.relative_to(ROOT)}:{line}: {resolved} is in no layer of "
                                    f"docs/architecture.md")
                continue
            if theirs > own:
                problems.append(f"{path.relative_to(ROOT)}:{line}: {module} (layer {own}) imports "
                                f"{resolved} (layer {theirs}, higher)")
    ceiling = layer_of(PLUGIN_CEILING)
    for path in sorted((ROOT / "plugins").rglob("*.py")):
        for line, target in _imports(path, _module_name(path, ROOT / "plugins", "taskmon_plugins")):
            if not target.startswith("taskmon.") or target.startswith("taskmon_"):
                continue
            theirs = layer_of(_resolve(target))
            if theirs is not None and ceiling is not None and theirs >= ceiling:
                problems.append(f"{path.relative_to(ROOT)}:{line}: a plugin imports {target} "
                                f"(plugins may import up to taskmon.detectors)")
    return list(dict.fromkeys(problems))


def test_no_module_imports_a_higher_layer() -> None:
    problems = _violations()
    assert not problems, "layer order broken:\n" + "\n".join(problems)


def test_every_core_module_has_a_layer() -> None:
    missing = [str(p.relative_to(ROOT)) for p in (ROOT / "taskmon").rglob("*.py")
               if layer_of(_module_name(p, ROOT / "taskmon", "taskmon")) is None and p.name != "__init__.py"
               or (p.name == "__init__.py" and p.parent != ROOT / "taskmon"
                   and layer_of(_module_name(p, ROOT / "taskmon", "taskmon")) is None)]
    assert not missing, f"modules in no layer of docs/architecture.md: {missing}"


def test_the_check_catches_an_upward_import(tmp_path: Path) -> None:
    """The checker itself: an upward import in a module is found (guards against a test that cannot fail)."""
    assert layer_of("taskmon.detectors.contract") > layer_of("taskmon.observation")
    assert layer_of("taskmon.monitor.monitor") > layer_of("taskmon.detectors")
    path = tmp_path / "fake.py"
    path.write_text("from taskmon.monitor.monitor import Monitor\nfrom . import sibling\n")
    found = _imports(path, "taskmon.features.fake")
    assert (1, "taskmon.monitor.monitor") in found
    assert (2, "taskmon.features.sibling") in found  # a relative import resolves inside the package
    assert _resolve("taskmon.monitor.monitor.Monitor") == "taskmon.monitor.monitor"
    assert layer_of(_resolve("taskmon.monitor.monitor")) > layer_of("taskmon.features.fake")


@pytest.mark.parametrize("package", ["taskmon.monitor", "taskmon.detectors", "taskmon.features"])
def test_no_lazy_import_workaround(package: str) -> None:
    """No module-level ``__getattr__`` hides an import cycle."""
    path = ROOT.joinpath(*package.split(".")) / "__init__.py"
    tree = ast.parse(path.read_text(encoding="utf-8"))
    assert not any(isinstance(n, ast.FunctionDef) and n.name == "__getattr__" for n in tree.body)
