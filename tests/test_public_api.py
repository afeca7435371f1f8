"""The typed surface users import: each module's ``__all__`` and the extension's ``_core.pyi``."""

import ast
import importlib
import inspect
from pathlib import Path

import pytest

import megaevent
from megaevent import _core

MODULES = ["megaevent", "megaevent.frames", "megaevent.noise", "megaevent.events", "megaevent.transforms", "megaevent.i2e",
           "megaevent.retrieval", "megaevent.eval", "megaevent.train"]
STUB = Path(megaevent.__file__).with_name("_core.pyi")


@pytest.mark.parametrize("name", MODULES)
def test_every_exported_name_exists_and_public_callables_are_documented(name):
    module = importlib.import_module(name)
    missing = [n for n in module.__all__ if not hasattr(module, n)]
    assert not missing, f"{name}.__all__ names what the module lacks: {missing}"
    undocumented = [
        n for n in module.__all__ if (inspect.isfunction(getattr(module, n)) or inspect.isclass(getattr(module, n))) and not inspect.getdoc(getattr(module, n))
    ]
    assert not undocumented, f"{name} exports without a docstring: {undocumented}"


def _stub_defs():
    tree = ast.parse(STUB.read_text())
    return {n.name: n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}


def _params(args: ast.arguments, skip_self=False):
    names = [a.arg for a in args.posonlyargs + args.args + args.kwonlyargs]
    return names[1:] if skip_self else names


def test_the_stub_declares_every_public_name_of_the_extension():
    declared = set(_stub_defs())
    exported = {n for n in dir(_core) if not n.startswith("_")}
    assert exported - declared == set(), f"_core exports names the stub lacks: {sorted(exported - declared)}"
    assert declared - exported == set(), f"the stub declares names _core lacks: {sorted(declared - exported)}"


def test_the_stub_signatures_name_the_extension_parameters():
    # Keyword calls from Python break silently under a stub whose parameter names drifted.
    for name, node in _stub_defs().items():
        if isinstance(node, ast.FunctionDef):
            assert _params(node.args) == list(inspect.signature(getattr(_core, name)).parameters), name
            continue
        cls = getattr(_core, name)
        for item in node.body:
            if isinstance(item, ast.FunctionDef) and item.name == "__init__":
                assert _params(item.args, skip_self=True) == list(inspect.signature(cls).parameters), f"{name}()"
            elif isinstance(item, ast.FunctionDef) and not item.name.startswith("__"):
                member = inspect.getattr_static(cls, item.name)
                if isinstance(member, property) or not callable(getattr(cls, item.name)):
                    continue
                runtime = [p for p in inspect.signature(getattr(cls, item.name)).parameters if p != "self"]
                assert _params(item.args, skip_self=True) == runtime, f"{name}.{item.name}"
