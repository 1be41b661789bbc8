"""The type stubs of the native module list what it has, with the same parameters, and every
public name of the package has a docstring."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import dualpose
from dualpose import _native

STUBS = Path(dualpose.__file__).with_name("_native.pyi")


def _stub_functions():
    tree = ast.parse(STUBS.read_text())
    functions, names = {}, set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            functions[node.name] = [a.arg for a in node.args.args]
        elif isinstance(node, ast.ClassDef):
            names.add(node.name)
            for item in node.body:
                if isinstance(item, ast.FunctionDef):
                    args = [a.arg for a in item.args.args if a.arg != "self"]
                    functions[f"{node.name}.{item.name}"] = args
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
    return functions, names | {n.split(".")[0] for n in functions}


def test_the_stubs_name_every_native_item_with_its_parameters():
    functions, names = _stub_functions()
    assert "score_folder" in functions and "Predictor.predict" in functions
    public = {n for n in dir(_native) if not n.startswith("_")} | {"__version__"}
    assert names == public
    for name, params in functions.items():
        owner, _, attr = name.rpartition(".")
        item = getattr(getattr(_native, owner) if owner else _native, attr)
        if isinstance(item, property) or not callable(item):
            continue
        native = [p for p in inspect.signature(item).parameters if p != "self"]
        assert native == params, name


def test_every_public_name_has_a_docstring():
    for name in dualpose.__all__:
        item = getattr(dualpose, name)
        if callable(item):
            assert inspect.getdoc(item), name
    for name, member in inspect.getmembers(dualpose.Predictor):
        if not name.startswith("_"):
            assert inspect.getdoc(member), f"Predictor.{name}"
