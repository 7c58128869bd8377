"""House rule (issue 13, step 5): the public core API (``sim/``) says what it takes and what it gives.

Google-style ``Args:`` / ``Returns:`` sections, as in mink: a public function or method with parameters
(other than ``self``/``cls``) has ``Args:``, one annotated to return something other than ``None`` has
``Returns:``, and every public class and function has a docstring. Properties and dunder methods are exempt
(a property's one-line docstring is welcome but not checked). Pure ``ast`` on the files: no bpy, no mujoco.
"""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SIM = REPO / "sim"


def _public(name: str) -> bool:
    return not name.startswith("_")


def _is_property(node: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    for dec in node.decorator_list:
        if isinstance(dec, ast.Name) and dec.id in ("property", "cached_property"):
            return True
        if isinstance(dec, ast.Attribute) and (dec.attr in ("setter", "deleter", "cached_property")):
            return True
    return False


def _takes_arguments(node: ast.FunctionDef | ast.AsyncFunctionDef, method: bool) -> bool:
    args = node.args
    positional = [*args.posonlyargs, *args.args]
    if method and positional and positional[0].arg in ("self", "cls"):
        positional = positional[1:]
    return bool(positional or args.kwonlyargs or args.vararg or args.kwarg)


def _returns_value(node: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    ret = node.returns
    if ret is None:
        return False
    if isinstance(ret, ast.Constant) and ret.value in (None, "None"):
        return False
    return not (isinstance(ret, ast.Name) and ret.id == "None")


def _check_function(node, where: str, method: bool, out: list[str]) -> None:
    name = node.name
    if name.startswith("__") and name.endswith("__"):
        return
    if not _public(name) or _is_property(node):
        return
    doc = ast.get_docstring(node)
    label = f"{where}:{node.lineno} {name}"
    if not doc:
        out.append(f"{label}: no docstring")
        return
    if _takes_arguments(node, method) and "Args:" not in doc:
        out.append(f"{label}: no Args:")
    if _returns_value(node) and "Returns:" not in doc and "Yields:" not in doc:
        out.append(f"{label}: no Returns:")


def offenders(root: Path = SIM) -> list[str]:
    """Every gap in the public API of the modules under ``root``, as ``file:line name: what``."""
    out: list[str] = []
    for path in sorted(root.glob("*.py")):
        where = path.relative_to(root.parent).as_posix()
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in tree.body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                _check_function(node, where, method=False, out=out)
            elif isinstance(node, ast.ClassDef) and _public(node.name):
                if not ast.get_docstring(node):
                    out.append(f"{where}:{node.lineno} {node.name}: no docstring")
                for item in node.body:
                    if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)):
                        _check_function(item, where, method=True, out=out)
    return out


def test_public_core_api_is_documented():
    found = offenders()
    assert not found, "public sim/ API without docstrings or Args:/Returns: sections:\n" + "\n".join(found)


def test_the_check_sees_a_gap(tmp_path):
    """The walk must be able to fail: an undocumented function, a missing Args: and a missing Returns:."""
    (tmp_path / "sim").mkdir()
    (tmp_path / "sim" / "m.py").write_text(
        "class A:\n"
        "    def f(self, x):\n"
        "        '''No sections.'''\n"
        "    @property\n"
        "    def p(self) -> int:\n"
        "        return 1\n"
        "def g() -> int:\n"
        "    '''Returns nothing said.'''\n"
        "def _private(x): pass\n"
        "def h(): pass\n", encoding="utf-8")
    assert offenders(tmp_path / "sim") == [
        "sim/m.py:1 A: no docstring",
        "sim/m.py:2 f: no Args:",
        "sim/m.py:7 g: no Returns:",
        "sim/m.py:10 h: no docstring",
    ]
