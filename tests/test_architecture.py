"""Guards of the architecture (STYLE habit 8): the engine stays pure."""

from __future__ import annotations

import ast
import importlib
import inspect
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
FORBIDDEN = {"fastapi", "pydantic", "pandas", "plotly", "sqlalchemy", "alembic", "starlette",
             "uvicorn", "pyarrow", "dask", "distributed", "app", "psycopg", "httpx", "requests",
             "csv", "json", "sqlite3"}


def _imported_roots(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    roots: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


def test_engine_imports_nothing_web_sql_or_file_format():
    offenders = {}
    for path in sorted((ROOT / "engine").rglob("*.py")):
        bad = _imported_roots(path) & FORBIDDEN
        if bad:
            offenders[path.name] = sorted(bad)
    assert offenders == {}


def test_every_public_engine_name_exists_and_is_documented():
    engine = importlib.import_module("engine")
    assert engine.__all__, "engine.__all__ is empty"
    for name in engine.__all__:
        obj = getattr(engine, name)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            assert inspect.getdoc(obj), f"engine.{name} has no docstring"


def test_the_catalogue_is_lazy_and_complete():
    engine = importlib.import_module("engine")
    assert set(engine.__all__) == set(engine._WHERE)
    for name in engine.__all__:
        assert name in engine.__doc__, f"engine.{name} is missing from the catalogue docstring"


# --------------------------------------------------------------------------- the engine's layers

#: The engine's modules, lowest layer first. A module may import modules of
#: lower layers only; within a layer only the arrows of SIDEWAYS are allowed.
#: Modules other branches are adding (series, archive, linear_fit, evidence)
#: are listed before they exist: a listed module may be missing, an engine
#: module missing from the table fails.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors",),                       # the exceptions
    ("types",),                        # Loop
    ("_jit",),                         # the numba cache helper (and the process's allocator setting)
    ("series", "archive", "split"),    # primitives on one series (some compiled) / the archive's sampling / the split
    ("valves", "compensators"),        # compiled valve and compensator kernels and their models
    ("simulate",),                     # the closed loop inlining both
    ("linear_fit",),                   # output-error linear fits
    ("identify",),                     # the Hammerstein search
    ("oscillation", "bicoherence", "yamashita", "quantify", "discriminators", "stickslip",
     "quality", "bench_tests"),        # the tests on the data
    ("model_check",),                  # the causes as model extensions
    ("advise",),                       # compensation advice and what-if on the loop model
    ("evidence",),                     # one evidence builder per test
    ("probability",),                  # P(stiction) from the evidence, calibrated
    ("diagnose",),                     # the one composition
    ("__init__",),                     # the catalogue (lazy: imports nothing at module level)
)

#: Imports allowed within a layer: (importer, imported).
SIDEWAYS = {
    ("bicoherence", "oscillation"),    # prepare_series: the series the tests share
    ("yamashita", "oscillation"),      # bandpass around the oscillation
    ("quantify", "oscillation"),       # bandpass, prepare_series, zero crossings, regularity
    ("quantify", "bicoherence"),       # filter_band: the ellipse on the band the bicoherence found
}


def _engine_modules() -> dict[str, pathlib.Path]:
    return {p.stem: p for p in sorted((ROOT / "engine").glob("*.py"))}


def _engine_imports(path: pathlib.Path, modules: set[str]) -> set[str]:
    """Engine modules ``path`` imports, at any depth (inside functions too).

    ``from engine import X`` counts as an import of the module X when X is a
    module, else of the package (``__init__``, the top of the table).
    """
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "engine":
                    found.add(parts[1] if len(parts) > 1 else "__init__")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                # relative: from . import x / from .x import y (inside the engine package)
                if node.module:
                    found.add(node.module.split(".")[0])
                else:
                    found.update(a.name if a.name in modules else "__init__" for a in node.names)
            elif node.module == "engine":
                found.update(a.name if a.name in modules else "__init__" for a in node.names)
            elif node.module and node.module.startswith("engine."):
                found.add(node.module.split(".")[1])
    found.discard(path.stem)
    return found


def _graph() -> dict[str, set[str]]:
    mods = _engine_modules()
    return {name: _engine_imports(path, set(mods)) for name, path in mods.items()}


def _layer_of() -> dict[str, int]:
    return {m: i for i, layer in enumerate(LAYERS) for m in layer}


def test_the_layer_table_names_every_module_once():
    listed = [m for layer in LAYERS for m in layer]
    assert len(listed) == len(set(listed)), "a module is listed in two layers"
    missing = sorted(set(_engine_modules()) - set(listed))
    assert missing == [], f"engine modules missing from LAYERS in tests/test_architecture.py: {missing}"
    layer = _layer_of()
    assert all(layer[a] == layer[b] for a, b in SIDEWAYS), "a SIDEWAYS arrow crosses layers"


def test_the_engine_import_graph_is_acyclic():
    graph = _graph()
    state: dict[str, int] = {}  # 1 on the path, 2 done
    path: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        path.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                cycle = path[path.index(d):] + [d]
                raise AssertionError("engine import cycle: " + " -> ".join(cycle))
            if d not in state:
                visit(d)
        path.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_every_engine_import_goes_down_the_layers():
    layer = _layer_of()
    graph = _graph()
    wrong = []
    for m, deps in sorted(graph.items()):
        for d in sorted(deps):
            if d not in layer or m not in layer:
                continue  # reported by the table test
            if layer[d] > layer[m] or (layer[d] == layer[m] and (m, d) not in SIDEWAYS):
                wrong.append(f"{m} -> {d}")
    assert wrong == [], f"engine imports against LAYERS (lower layers only): {wrong}"


def test_the_import_scan_sees_imports_inside_functions(tmp_path: pathlib.Path):
    src = tmp_path / "probe.py"
    src.write_text("from engine import valves, InputError\n"
                   "def f():\n    from engine.advise import advise\n    import engine.simulate as s\n")
    assert _engine_imports(src, {"valves", "advise", "simulate"}) == {"valves", "__init__", "advise",
                                                                      "simulate"}
