"""Layers talk through public interfaces: no module reads another module's private names.

The rule, checked on the AST of every .py file of opvc_codegen/, runtime/, examples/ and tests/:

- `X._name` (one leading underscore, not a dunder) is allowed in file F iff `_name` is one of F's own
  names: assigned as `self._name`/`cls._name`, a class attribute or method of a class in F, or a
  module-level function, class or global of F. So `obj._field` inside the module that defines the
  class owning `_field` is fine; `module._helper`, `profile._tab_x` or `numpy._internal` from anywhere
  else is not. `self._name`/`cls._name` are always allowed (a subclass's own state).
- `from M import _name` is rejected in every file (a private name does not cross a module boundary).
- The same holds for a private name given as a string: `getattr(x, "_name")`, `setattr`,
  `hasattr`, `delattr`, `monkeypatch.setattr(x, "_name", ...)` and `monkeypatch.setattr("m._name", ...)`.
- The only underscore names of other code that are public by contract are namedtuple's
  (`_replace`, `_asdict`, `_fields`, `_make`): they are allowed.

A test holds the product to its public names too: a private helper that a test needs (a fast
form held to its reference form) is a public name of its module.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHECKED = ("opvc_codegen", "runtime", "examples", "tests")
NAMEDTUPLE_API = frozenset({"_replace", "_asdict", "_fields", "_make", "_field_defaults"})
BY_NAME = frozenset({"getattr", "setattr", "hasattr", "delattr"})


def _is_private(name):
    return isinstance(name, str) and name.startswith("_") and not name.startswith("__") and name != "_"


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


def _on_self(node):
    return isinstance(node, ast.Name) and node.id in ("self", "cls")


def _by_name(node):
    """The private name a getattr/setattr/hasattr/delattr or monkeypatch.setattr/delattr call
    names as a string literal, else None."""
    f = node.func
    name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
    if name not in BY_NAME or not node.args:
        return None
    first = node.args[0]
    if isinstance(first, ast.Constant) and isinstance(first.value, str) and isinstance(f, ast.Attribute):
        last = first.value.rsplit(".", 1)[-1]  # monkeypatch.setattr("pkg.mod._name", value)
        return last if "." in first.value and _is_private(last) else None
    if len(node.args) >= 2 and not _on_self(first) and isinstance(node.args[1], ast.Constant) \
            and _is_private(node.args[1].value):
        return node.args[1].value
    return None


def violations(source, filename="<snippet>"):
    """The private accesses of `source` that the rule rejects, as (file, line, text)."""
    tree = ast.parse(source, filename=filename)
    own = own_names(tree) | NAMEDTUPLE_API
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _is_private(node.attr):
            if not _on_self(node.value) and node.attr not in own:
                bad.append((node.lineno, node.col_offset, ast.unparse(node)))
        elif isinstance(node, ast.Call):
            name = _by_name(node)
            if name is not None and name not in own:
                bad.append((node.lineno, node.col_offset, ast.unparse(node)))
        elif isinstance(node, ast.ImportFrom):
            for alias in node.names:
                if _is_private(alias.name):
                    bad.append((node.lineno, node.col_offset, f"from {node.module} import {alias.name}"))
    return [(filename, line, text) for line, _, text in sorted(bad)]


def checked_files():
    return [p for d in CHECKED for p in sorted((ROOT / d).rglob("*.py"))]


def test_no_private_state_read_across_modules():
    files = checked_files()
    assert len(files) > 80
    found = [v for p in files for v in violations(p.read_text(), p.relative_to(ROOT).as_posix())]
    bad = [f"{f}:{line}: {text}" for f, line, text in found]
    assert not bad, "private names read across modules:\n" + "\n".join(bad)


def test_the_rule_rejects_and_allows_what_it_says():
    src = ("from m import _hidden, shown\n"
           "class A:\n"
           "    _k = 1\n"
           "    def __init__(self):\n"
           "        self._x = 0\n"
           "    def _helper(self):\n"
           "        return self._y, getattr(self, '_z', None)\n"
           "def _f(a, b, t):\n"
           "    return a._x + a._k + b._helper() + t._replace(x=1).__class__ + getattr(a, '_x')\n"
           "def g(prof, mod, monkeypatch):\n"
           "    monkeypatch.setattr(mod, '_MEMO', {})\n"
           "    monkeypatch.setattr('pkg.mod._MEMO', {})\n"
           "    monkeypatch.setattr(mod, 'public', 1)\n"
           "    return prof._tab_s + mod._f + prof.tables + getattr(prof, '__dict__') + hasattr(mod, '_c')\n")
    assert [text for _, _, text in violations(src)] == [
        "from m import _hidden", "monkeypatch.setattr(mod, '_MEMO', {})",
        "monkeypatch.setattr('pkg.mod._MEMO', {})", "prof._tab_s", "hasattr(mod, '_c')"]
