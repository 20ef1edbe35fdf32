"""The code's shape, as the contributors' contract states it (issue 26's measured goals): short
functions in the env and the controllers, compiled functions taking named groups of arrays
instead of long positional lists, and no module reaching into another's private names.

Static checks over the source (`ast`), so they run in a second and name the place at fault."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = ("gt_tracking_env", "baselines", "gt_tracking_harness")
#: The compiled forms (numba) call each other across packages: the controllers' kernels read the
#: env's compiled model and engine, which numba needs as the compiled functions themselves.
KERNEL_MODULES = {"_kernels", "_batch_kernels"}
MAX_FUNCTION_LINES = 80
MAX_COMPILED_PARAMETERS = 15
#: Other projects' private attributes we read, each because that project has no public way:
#: (file, attribute): why.
FOREIGN_PRIVATE = {
    ("gt_tracking_env/_chipmunk.py", "_space"): "pymunk's cffi handle of a space (chipmunk C calls)",
    ("gt_tracking_env/_chipmunk.py", "_body"): "pymunk's cffi handle of a body",
    ("gt_tracking_env/_chipmunk.py", "_shape"): "pymunk's cffi handle of a shape",
    ("gt_tracking_env/compile_notice.py", "_cache"): "numba's cache of a dispatcher (is it compiled?)",
    ("gt_tracking_env/compile_notice.py", "_cache_file"): "numba's cache file of a dispatcher",
    ("gt_tracking_env/compile_notice.py", "_load_index"): "numba's own reading of a cache index (is it fresh?)",
    ("gt_tracking_harness/commands/train_ppo.py", "_n_updates"): "SB3 saves but does not restore it",
    ("gt_tracking_harness/execution.py", "_exit"): "os._exit: public despite its name (leave without cleanup)",
}


def sources(*packages: str) -> list[tuple[str, ast.Module]]:
    found = []
    for package in packages:
        for path in sorted((ROOT / package).rglob("*.py")):
            if "__pycache__" not in path.parts:
                found.append((path.relative_to(ROOT).as_posix(), ast.parse(path.read_text(), filename=str(path))))
    return found


#: A named tuple's public methods and attributes (underscored so as not to clash with fields).
NAMEDTUPLE_API = {"_fields", "_field_defaults", "_asdict", "_replace", "_make"}


def is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__") and name not in NAMEDTUPLE_API


def is_compiled(function: ast.FunctionDef) -> bool:
    return any("jit" in ast.unparse(d) for d in function.decorator_list)


def long_functions(tree: ast.Module) -> list[str]:
    return [f"{n.name} ({n.end_lineno - n.lineno + 1} lines, line {n.lineno})" for n in ast.walk(tree)
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.end_lineno - n.lineno + 1 > MAX_FUNCTION_LINES]


def wide_compiled_functions(tree: ast.Module) -> list[str]:
    out = []
    for n in ast.walk(tree):
        if isinstance(n, ast.FunctionDef) and is_compiled(n):
            count = len(n.args.posonlyargs) + len(n.args.args) + len(n.args.kwonlyargs)
            if count > MAX_COMPILED_PARAMETERS:
                out.append(f"{n.name} ({count} parameters, line {n.lineno})")
    return out


def private_reaches(path: str, tree: ast.Module) -> list[str]:
    """Private names of our packages this module uses from another module: `from m import _x`,
    `from package import _module` across packages (the compiled forms excepted), `m._x`
    on a module imported as `m`, and other projects' private attributes not in FOREIGN_PRIVATE."""
    parts = path[:-3].split("/")
    package, module = parts[0], parts[-1]
    kernel = module in KERNEL_MODULES
    out, our_modules = [], set()
    for n in ast.walk(tree):
        if isinstance(n, ast.ImportFrom):
            source = n.module or ""
            absolute = source if n.level == 0 else package + ("." + source if source else "")
            if absolute.split(".")[0] not in OURS:
                continue
            source_module = absolute.split(".")[-1]
            for alias in n.names:
                our_modules.add(alias.asname or alias.name)
                if not is_private(alias.name):
                    continue
                crosses = absolute.split(".")[0] != package
                if source_module == absolute.split(".")[0]:  # `from package import _module`
                    if crosses and not (kernel and alias.name in KERNEL_MODULES):
                        out.append(f"line {n.lineno}: from {absolute} import {alias.name}")
                else:  # `from package.module import _name`: another module's private name
                    out.append(f"line {n.lineno}: from {absolute} import {alias.name}")
            if is_private(source_module) and absolute.split(".")[0] != package and not kernel:
                out.append(f"line {n.lineno}: from {absolute} import ...")
        elif isinstance(n, ast.Import):
            for alias in n.names:
                if alias.name.split(".")[0] in OURS:
                    our_modules.add(alias.asname or alias.name.split(".")[0])
    for n in ast.walk(tree):
        if isinstance(n, ast.Attribute) and is_private(n.attr) and isinstance(n.value, ast.Name):
            owner = n.value.id
            if owner in ("self", "cls"):
                continue
            if owner in our_modules:
                out.append(f"line {n.lineno}: {owner}.{n.attr}")
            elif (path, n.attr) not in FOREIGN_PRIVATE and n.attr not in defined_names(tree):
                out.append(f"line {n.lineno}: {owner}.{n.attr} (another project's private name?)")
    return out


def defined_names(tree: ast.Module) -> set[str]:
    """Attribute names this module itself defines (`self._x = ...`, methods, class fields): a
    private attribute of its own classes' objects may be read anywhere in the module."""
    names = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.Attribute) and isinstance(n.ctx, ast.Store):
            names.add(n.attr)
        elif isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(n.name)
        elif isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name):
            names.add(n.target.id)
    return names


@pytest.mark.parametrize("path,tree", sources("gt_tracking_env", "baselines"), ids=lambda x: x if isinstance(x, str) else "")
def test_no_function_over_80_lines_and_no_compiled_function_over_15_parameters(path, tree):
    assert not long_functions(tree), f"{path}: functions over {MAX_FUNCTION_LINES} lines: {long_functions(tree)}"
    assert not wide_compiled_functions(tree), \
        f"{path}: compiled functions over {MAX_COMPILED_PARAMETERS} parameters (pass a named group): " \
        f"{wide_compiled_functions(tree)}"


@pytest.mark.parametrize("path,tree", sources(*OURS), ids=lambda x: x if isinstance(x, str) else "")
def test_no_module_uses_another_modules_private_names(path, tree):
    reaches = private_reaches(path, tree)
    assert not reaches, f"{path} uses private names of other modules (make them public or move the code): {reaches}"


def test_the_checks_find_what_they_look_for():
    """Crafted sources, one per rule, so that a check that finds nothing is seen to fail."""
    body = "\n".join(f"    x = {k}" for k in range(MAX_FUNCTION_LINES))
    assert long_functions(ast.parse(f"def f():\n{body}\n"))
    assert not long_functions(ast.parse(f"def f():\n{body[:body.rindex(chr(10))]}\n"))
    wide = ", ".join(f"a{k}" for k in range(MAX_COMPILED_PARAMETERS + 1))
    assert wide_compiled_functions(ast.parse(f"@njit(cache=True)\ndef f({wide}):\n    pass\n"))
    assert not wide_compiled_functions(ast.parse(f"def f({wide}):\n    pass\n"))  # not compiled: not counted
    harness = "gt_tracking_harness/x.py"
    assert private_reaches(harness, ast.parse("from baselines import _batch_kernels\n"))
    assert private_reaches(harness, ast.parse("from baselines._kernels import search\n"))
    assert private_reaches(harness, ast.parse("from baselines.batch import _worlds\n"))
    assert private_reaches(harness, ast.parse("from baselines import batch\nbatch._CompiledInfos\n"))
    assert private_reaches(harness, ast.parse("import numba\nnumba._internal\n"))
    assert not private_reaches(harness, ast.parse("from baselines import batch\nbatch.InfoArrays._fields\n"))
    assert private_reaches("baselines/_kernels.py", ast.parse("from gt_tracking_env._kernels import _chosen\n"))
    assert not private_reaches("baselines/_kernels.py", ast.parse("from gt_tracking_env._kernels import chosen\n"))
    assert not private_reaches("baselines/batch.py", ast.parse("from . import _batch_kernels\n"))
    assert not private_reaches(harness, ast.parse("class A:\n    def f(self, o):\n        self._x = 1\n        return o._x\n"))
