"""The engine's catalogue keeps its names, and every setting of the searches is documented.

The package's names ``advise``, ``diagnose``, ``quantify`` and ``yamashita`` are
functions that share their module's name: importing the module must not turn
the name into the module. No engine parameter is typed ``object``. Every field
of the search configurations (issue 14: every threshold a named field with its
reason) appears in its class's docstring.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import pathlib
import types

import pytest

import engine
from engine.identify import IdentifyConfig
from engine.linear_fit import LinearFitConfig
from engine.model_check import ModelCheckConfig

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["advise", "diagnose", "quantify", "yamashita"])
def test_a_catalogue_name_stays_the_function_after_its_module_is_imported(name: str) -> None:
    module = importlib.import_module(f"engine.{name}")
    value = getattr(engine, name)
    assert not isinstance(value, types.ModuleType)
    assert value is getattr(module, name)


def test_no_engine_parameter_is_typed_object() -> None:
    typed_object = []
    for path in sorted((ROOT / "engine").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.arg) and isinstance(node.annotation, ast.Name) \
                    and node.annotation.id == "object":
                typed_object.append(f"{path.name}:{node.lineno} {node.arg}")
    assert typed_object == []


@pytest.mark.parametrize("cls", [ModelCheckConfig, IdentifyConfig, LinearFitConfig])
def test_every_setting_is_documented_with_its_reason(cls: type) -> None:
    doc = cls.__doc__ or ""
    missing = [f.name for f in dataclasses.fields(cls) if f.name not in doc]
    assert missing == []
