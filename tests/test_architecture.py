"""The package's layering (docs/architecture.md), checked over the import statements with ast.

Every module of generator/ belongs to a layer; a module may import from its own layer and from
the layers listed as allowed below it, nothing else (imports inside functions count too), and
the module import graph has no cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "generator"

#: layer -> the layers it may import from (besides itself). The foundation modules (errors,
#: files, designs, the package's __init__) are importable by all.
ALLOWED = {
    "foundation": set(),
    "model": {"foundation"},
    "lpv": {"foundation", "model"},
    "synthesis": {"foundation", "model", "lpv"},
    "fmu": {"foundation", "model", "lpv", "synthesis"},
    "sim": {"foundation"},
    "interop": {"foundation", "model", "lpv", "synthesis", "fmu", "sim"},
    "experiment": {"foundation", "model", "lpv", "synthesis", "fmu", "sim", "interop"},
    # a controller class: its synthesis, FMU sources, JSON and references, over every stage
    "controllers": {"foundation", "model", "lpv", "synthesis", "fmu", "sim", "interop",
                    "experiment"},
    "report": {"foundation", "model", "lpv", "synthesis", "fmu", "sim", "interop", "experiment",
               "controllers"},
    "campaign": {"foundation", "model", "lpv", "synthesis", "fmu", "sim", "interop", "experiment",
                 "controllers", "report"},
    "top": {"foundation", "model", "lpv", "synthesis", "fmu", "sim", "interop", "experiment",
            "controllers", "report", "campaign"},
}
#: controllers/base.py (the interface, importing nothing of the package) is foundation: the
#: registry (designs.py) and every stage name the interface; the classes themselves are reached
#: through the registry alone (designs.CONTROLLER_CLASSES, imported by name on first use)
FOUNDATION = {"generator", "generator.errors", "generator.files", "generator.designs", "generator.cores",
              "generator.lazy", "generator.__init__", "generator.controllers", "generator.controllers.base"}
TOP = {"generator.cli", "generator.cli_campaign", "generator.cli_tables", "generator.workflow",
       "generator.api", "generator.__main__"}
#: the CLI layer: argparse and printing over the library's functions
CLI = {"generator.cli", "generator.cli_campaign", "generator.cli_tables"}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module: str) -> str:
    if module in FOUNDATION:
        return "foundation"
    if module in TOP:
        return "top"
    parts = module.split(".")
    if len(parts) >= 2 and parts[1] in ALLOWED:
        return parts[1]
    raise AssertionError(f"{module}: not assigned to a layer (add it to tests/test_architecture.py "
                         f"and docs/architecture.md)")


def imports_of(path: Path, module: str) -> set[str]:
    """Every generator module imported by `path` (absolute or relative, at any depth)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "generator"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "generator":
                continue
            if node.module is None or target in _ALL:
                # `from . import x`: x may be a submodule
                subs = {f"{target}.{a.name}" for a in node.names}
                found |= (subs & _ALL) or {target}
            else:
                found.add(target)
    return {m for m in found if m != module}


_FILES = {module_name(p): p for p in PACKAGE.rglob("*.py")}
_ALL = set(_FILES)


def _graph() -> dict[str, set[str]]:
    graph = {}
    for module, path in _FILES.items():
        deps = set()
        for target in imports_of(path, module):
            # an import of a name from a package resolves to the package's __init__
            while target not in _ALL and "." in target:
                target = target.rpartition(".")[0]
            deps.add(target)
        graph[module] = deps - {module}
    return graph


def test_every_module_has_a_layer():
    for module in _FILES:
        layer_of(module)


def test_imports_follow_the_layers():
    bad = []
    for module, deps in _graph().items():
        mine = layer_of(module)
        for dep in deps:
            theirs = layer_of(dep)
            if theirs != mine and theirs not in ALLOWED[mine]:
                bad.append(f"{module} ({mine}) imports {dep} ({theirs})")
    assert not bad, "imports against docs/architecture.md:\n" + "\n".join(sorted(bad))


def test_no_import_cycle():
    graph = _graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(node, stack):
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            # a package's __init__ importing its own submodules is not a cycle of modules
            if node == dep.rpartition(".")[0] and not dep.startswith(node + ".__"):
                continue
            if state.get(dep) == 1:
                cycles.append(" -> ".join(stack[stack.index(dep):] + [dep]))
            elif dep not in state:
                visit(dep, stack)
        stack.pop()
        state[node] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_the_checker_sees_a_forbidden_direction(tmp_path):
    """The check itself: sim importing the model layer is reported."""
    module = "generator.sim.fake"
    path = tmp_path / "fake.py"
    path.write_text("from ..model.plant import Plant\n")
    deps = imports_of(path, module)
    assert deps == {"generator.model.plant"}
    assert layer_of("generator.model.plant") not in ALLOWED[layer_of(module)]


def test_no_argparse_below_the_cli():
    users = [m for m, p in _FILES.items()
             if m not in CLI and ("argparse" in p.read_text() or "Namespace" in p.read_text())]
    assert users == [], f"argparse below the CLI layer: {users}"


def test_the_cli_imports_no_private_name():
    """cli.py, cli_campaign.py and cli_tables.py import the library's functions and constants
    from the modules that define them (the public API, generator.__all__, is for users and
    holds none of the CLI's plumbing), never a module's private `_name`."""
    bad = []
    for module in CLI:
        for node in ast.walk(ast.parse(_FILES[module].read_text())):
            if isinstance(node, ast.ImportFrom):
                bad += [f"{module} imports {node.module or '.'}.{a.name}" for a in node.names
                        if a.name.startswith("_") and a.name != "__version__"]
    assert not bad, "\n".join(bad)


def _error_base(name: str, errors: set[str]) -> bool:
    import builtins
    known = getattr(builtins, name, None)
    return name in errors or (isinstance(known, type) and issubclass(known, BaseException))


def test_every_error_class_lives_in_errors_py():
    """docs/architecture.md: errors.py holds every error class (no exception defined elsewhere)."""
    tree = ast.parse((PACKAGE / "errors.py").read_text())
    errors = {n.name for n in tree.body if isinstance(n, ast.ClassDef)}
    assert {"LpvFmuError", "CampaignError", "ExportError", "UsageError"} <= errors
    elsewhere = []
    for module, path in _FILES.items():
        if module == "generator.errors":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef):
                bases = {b.attr if isinstance(b, ast.Attribute) else getattr(b, "id", "") for b in node.bases}
                if any(_error_base(b, errors) for b in bases):
                    elsewhere.append(f"{module}.{node.name}")
    assert not elsewhere, f"exception classes outside errors.py: {elsewhere}"


# ---- one room per controller class: no stage tests which class it holds ----------------------

#: the spellings of a class switch: a controller's `kind`, a design's `structure`, a kernel's
#: entry points, a JSON's class marks (the registry and the class modules may read them)
CLASS_SWITCHES = (
    r"\.structure\s*[!=]=", r"structure\s*[!=]=\s*[\"']", r"[\"']kind[\"']\s*,\s*None\)",
    r"kind\s*[!=]=\s*[\"'](sampled|injection|lpv|lti)[\"']", r"hasattr\(lib",
    r"(raw|data)\.get\([\"']sampled[\"']\)", r"isinstance\([^)]*(Injection|Sampled)",
    r"getattr\([^)]*[\"'](fit|channels)[\"']",
    r"\.get\([\"']form[\"']\)\s*[!=]=",
    # a design's name stands for its class nowhere (designs.py: "nothing else compares names")
    r"[!=]=\s*[\"'](l2|li2|li2x|lti)[\"']",
)
#: where the class is decided: the registry and the classes' own modules
CLASS_ROOMS = {"generator.designs"} | {m for m in _ALL if m.startswith("generator.controllers.")}


def class_switches(text: str) -> list[str]:
    import re
    return [line.strip() for line in text.splitlines()
            if any(re.search(p, line) for p in CLASS_SWITCHES)]


def test_no_class_switch_outside_the_classes():
    """Stages call the controller-class interface (controllers/base.py); only the registry and
    the classes read which class a design, a controller or a JSON is."""
    bad = {m: found for m, p in _FILES.items()
           if m not in CLASS_ROOMS and (found := class_switches(p.read_text()))}
    assert not bad, f"class switches outside generator/controllers/ and designs.py: {bad}"


def test_the_switch_checker_sees_every_spelling():
    seen = ['if design.structure == "injection":', 'getattr(controller, "kind", None) == "sampled"',
            'if hasattr(lib, "ref_inj_sampled_data"):', 'if raw.get("sampled"):',
            'a = None if data.get("sampled") else 1', 'if realized.kind != "lpv":',
            'if getattr(inc, "fit", None) is not None:',
            'if (data.get("realization") or {}).get("form") == "injection":',
            'if design.name == "li2x":']
    assert all(class_switches(line) for line in seen)
    assert not class_switches('cls = class_of(controller)\nsampled = i.sampled\nkind = "gain"')


# ---- the test tree (issue 15): folders that mirror the packages, no test file imports another ----

TESTS = Path(__file__).resolve().parent
#: tests/<folder> for each package, plus cli/ and e2e/ for the end-to-end tests
TEST_FOLDERS = ("model", "lpv", "synthesis", "fmu", "sim", "interop", "experiment", "campaign", "cli", "e2e",
                "docs")


def _test_files() -> list[Path]:
    return sorted(p for p in TESTS.rglob("test_*.py") if "__pycache__" not in p.parts)


def imported_test_modules(path: Path) -> set[str]:
    """The test modules (test_*, conftest) that `path` imports, at any depth, by any spelling."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module or ""] + ([a.name for a in node.names] if node.level else [])
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", None))
              in ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant)):
            names = [str(node.args[0].value)]
        else:
            continue
        found |= {n for n in names for part in n.split(".") if part.startswith("test_") or part == "conftest"}
    return found


def test_no_test_file_imports_another_test_file():
    """Shared code is a conftest.py fixture or a tests/testkit helper, never another test file
    (nor conftest.py itself): the session cache is then the only one."""
    files = _test_files() + sorted(TESTS.rglob("conftest.py")) + sorted((TESTS / "testkit").rglob("*.py"))
    bad = {str(p.relative_to(TESTS)): sorted(m) for p in files if (m := imported_test_modules(p))}
    assert not bad, f"test files importing test modules: {bad}"


def test_the_test_checker_sees_every_spelling(tmp_path):
    path = tmp_path / "test_fake.py"
    path.write_text("import os\nfrom testkit import ROOT\nfrom test_codegen import built_fmu\n"
                    "def f():\n    import fmu.test_cosim\n    from . import test_x\n    from conftest import X\n"
                    "    importlib.import_module('test_y')\n")
    assert imported_test_modules(path) == {"test_codegen", "fmu.test_cosim", "test_x", "conftest", "test_y"}


def test_the_tests_mirror_the_packages():
    """Every test file is in its package's folder (tests/<package>/, or tests/cli, tests/e2e;
    only this file stays at the root) and its basename is unique across the tree."""
    files = _test_files()
    assert all((TESTS / folder).is_dir() for folder in TEST_FOLDERS)
    # a package added later (generator/<name>/) gets its tests/<name>/
    folders = set(TEST_FOLDERS) | {p.parent.name for p in PACKAGE.glob("*/__init__.py")}
    misplaced = [str(p.relative_to(TESTS)) for p in files
                 if p.parent != TESTS and p.relative_to(TESTS).parts[0] not in folders]
    at_root = [p.name for p in files if p.parent == TESTS and p.name != Path(__file__).name]
    assert not misplaced and not at_root, f"move into tests/<package>/: {misplaced + at_root}"
    names = [p.name for p in files]
    assert len(names) == len(set(names)), sorted({n for n in names if names.count(n) > 1})


def test_no_test_file_shadows_a_shared_fixture():
    """A module-level function named like a fixture of tests/conftest.py (test_codegen's
    `duffing()`, test_export's own `designs`) hides the session's object behind another one."""
    def fixtures(path: Path) -> set[str]:
        return {n.name for n in ast.parse(path.read_text()).body if isinstance(n, ast.FunctionDef)
                and any("fixture" in ast.unparse(d) for d in n.decorator_list)}

    shared = fixtures(TESTS / "conftest.py")
    assert {"designs", "duffing", "built_fmu", "controller_of", "artifacts"} <= shared
    bad = {str(p.relative_to(TESTS)): sorted(names) for p in _test_files()
           if (names := shared & {n.name for n in ast.parse(p.read_text()).body
                                  if isinstance(n, (ast.FunctionDef, ast.ClassDef))})}
    assert not bad, f"module-level names that shadow tests/conftest.py fixtures: {bad}"


def test_every_package_is_installed():
    """A non-editable install (`pip install .`, what the quick start and CI do) ships only the
    packages pyproject.toml lists: a new folder of generator/ missing there imports from a
    checkout but not from the installed tool."""
    import tomllib

    root = Path(__file__).resolve().parents[1]
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(root).parts) for p in (root / "generator").rglob("__init__.py")}
    assert found <= listed, f"add to [tool.setuptools] packages: {sorted(found - listed)}"
