"""The package's two sides (docs/layout.md): the flight side never imports the tooling side, and no
module imports itself round a circle.

The flight side is what ``touchdownd run`` flies with: the daemon, perception, the policies, the
vehicle ports (MAVSDK and the DJI bridge's), the ground map and the records, geometry and
configuration beneath them. The tooling side (simulator, benches, SITL drivers, fault campaign,
training, terrain building, the marker study, the PSDK emulator, plots, docs generation) imports
flight code to exercise it, never the reverse; the entry points (``cli``, ``check``, ``ctl``) may
import both. Imports are read from the source (every ``import``, also inside functions).
"""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).parents[1] / "touchdownd"

# the flight side, by module prefix (a package covers its modules)
FLIGHT = (
    "touchdownd.daemon",
    "touchdownd.perception",
    "touchdownd.policy",
    "touchdownd.vehicle",
    "touchdownd.groundmap",
    "touchdownd.records",
    "touchdownd.geometry",
    "touchdownd.config",
    "touchdownd.schema",
    "touchdownd.camera_model",
    "touchdownd.observe",
    "touchdownd.precland",
    "touchdownd.flightlog",
    "touchdownd.psdk.vehicle",
    "touchdownd.psdk.video",
    "touchdownd.psdk.protocol",
)
ENTRY = ("touchdownd.cli", "touchdownd.check", "touchdownd.ctl", "touchdownd.extras")


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        parts = p.relative_to(PKG.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The touchdownd modules ``path`` imports (the module itself, or ``pkg.name`` when a
    ``from pkg import name`` names a module)."""
    got: set[str] = set()
    for n in ast.walk(ast.parse(path.read_text())):
        if isinstance(n, ast.ImportFrom) and n.module and n.level == 0 and n.module.startswith("touchdownd"):
            got.add(n.module)
            got.update(f"{n.module}.{a.name}" for a in n.names if f"{n.module}.{a.name}" in modules)
        elif isinstance(n, ast.Import):
            got.update(a.name for a in n.names if a.name.startswith("touchdownd"))
    return {m for m in got if m in modules and m != "touchdownd"}


def side(module: str) -> str:
    if any(module == p or module.startswith(p + ".") for p in FLIGHT):
        return "flight"
    return "entry" if module in ENTRY else "tooling"


def test_the_flight_side_never_imports_the_tooling_side():
    mods = _modules()
    wrong = {
        m: sorted(t for t in _imports(p, mods) if side(t) == "tooling") for m, p in mods.items() if side(m) == "flight"
    }
    wrong = {m: ts for m, ts in wrong.items() if ts}
    assert not wrong, f"flight modules importing tooling: {wrong}"


def test_no_import_circle():
    mods = _modules()
    graph = {m: _imports(p, mods) for m, p in mods.items()}
    # Tarjan's strongly connected components; a package importing its own module is not a circle
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    circles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w.startswith(v + ".") or v.startswith(w + "."):
                continue  # a package and its own module
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(sorted(comp))

    for m in sorted(graph):
        if m not in index:
            visit(m)
    assert not circles, f"import circles: {circles}"


def test_every_module_is_on_a_side_the_layout_page_names():
    """docs/layout.md names each top-level part of the package (a new folder or module must be placed)."""
    page = (PKG.parent / "docs" / "layout.md").read_text()
    tops = {m.split(".")[1] for m in _modules() if m.count(".") >= 1}
    missing = sorted(t for t in tops if f"`{t}" not in page)
    assert not missing, f"not on docs/layout.md: {missing}"
