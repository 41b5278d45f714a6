"""The type stub yade_fe2/_core.pyi names exactly what the compiled core binds."""
import ast
import os

from yade_fe2 import _core

STUB = os.path.join(os.path.dirname(_core.__file__), "_core.pyi")


def _public(obj):
    return {n for n in dir(obj) if not n.startswith("_")}


def _stub_names():
    tree = ast.parse(open(STUB).read())
    out = {}
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
            names = set()
            for item in node.body:
                if isinstance(item, ast.FunctionDef) and not item.name.startswith("_"):
                    names.add(item.name)
                elif isinstance(item, ast.AnnAssign):
                    names.add(item.target.id)
            out[node.name] = names
        elif isinstance(node, ast.FunctionDef):
            out[node.name] = None
    return out


def test_stub_matches_the_module():
    stub = _stub_names()
    assert set(stub) == _public(_core), "the stub's classes and functions are not the module's"
    for name, members in stub.items():
        if members is not None:
            assert members == _public(getattr(_core, name)), f"{name}: stub and binding differ"
