"""Layers talk through public interfaces: no module reads another module's private names.

The rule, checked on the AST of every .py file of the product, opvc_codegen/ and runtime/:

- `X._name` (one leading underscore, not a dunder) is allowed in file F iff `_name` is one of F's own
  names: assigned as `self._name`/`cls._name`, a class attribute or method of a class in F, or a
  module-level function, class or global of F. So `obj._field` inside the module that defines the
  class owning `_field` is fine; `module._helper`, `profile._tab_x` or `numpy._internal` from anywhere
  else is not. `self._name`/`cls._name` are always allowed (a subclass's own state).
- `from M import _name` is rejected in every file (a private name does not cross a module boundary).
- The only underscore names of other code that are public by contract are namedtuple's
  (`_replace`, `_asdict`, `_fields`, `_make`): they are allowed.

tests/ is not checked: a test may call a module's private helper to hold it to its reference form
(the braking look-ahead's CasADi backward step against the reference, the QP's fast and exact paths), which is the
point of a white-box test; the product's layers talk through public names only.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHECKED = ("opvc_codegen", "runtime")
NAMEDTUPLE_API = frozenset({"_replace", "_asdict", "_fields", "_make", "_field_defaults"})


def _is_private(name):
    return name.startswith("_") and not name.startswith("__") and name != "_"


def own_names(tree):
    """Every private name file `tree` defines: self./cls. attributes, class members, module globals."""
    own = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store) \
                and isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
            own.add(node.attr)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            own.add(node.name)
    for scope in [tree] + [n for n in ast.walk(tree) if isinstance(n, ast.ClassDef)]:
        for stmt in scope.body:
            targets = []
            if isinstance(stmt, ast.Assign):
                targets = stmt.targets
            elif isinstance(stmt, (ast.AnnAssign, ast.AugAssign)):
                targets = [stmt.target]
            for t in targets:
                for n in ast.walk(t):
                    if isinstance(n, ast.Name):
                        own.add(n.id)
    return {n for n in own if _is_private(n)}


def violations(source, filename="<snippet>"):
    """The private accesses of `source` that the rule rejects, as 'file:line: text' strings."""
    tree = ast.parse(source, filename=filename)
    own = own_names(tree)
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _is_private(node.attr):
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            if node.attr in own or node.attr in NAMEDTUPLE_API:
                continue
            bad.append(f"{filename}:{node.lineno}: {ast.unparse(node)}")
        elif isinstance(node, ast.ImportFrom):
            for alias in node.names:
                if _is_private(alias.name):
                    bad.append(f"{filename}:{node.lineno}: from {node.module} import {alias.name}")
    return sorted(bad, key=lambda v: int(v.split(":")[1]))


def test_no_private_state_read_across_modules():
    bad = []
    files = [p for d in CHECKED for p in sorted((ROOT / d).rglob("*.py"))]
    assert len(files) > 30
    for path in files:
        bad += violations(path.read_text(), str(path.relative_to(ROOT)))
    assert not bad, "private names read across modules:\n" + "\n".join(bad)


def test_the_rule_rejects_and_allows_what_it_says():
    src = ("from m import _hidden, shown\n"
           "class A:\n"
           "    _k = 1\n"
           "    def __init__(self):\n"
           "        self._x = 0\n"
           "    def _helper(self):\n"
           "        return self._y\n"
           "def _f(a, b, t):\n"
           "    return a._x + a._k + b._helper() + t._replace(x=1).__class__\n"
           "def g(prof, mod):\n"
           "    return prof._tab_s + mod._f + prof.tables\n")
    assert [v.split(": ", 1)[1] for v in violations(src)] == [
        "from m import _hidden", "prof._tab_s"]
