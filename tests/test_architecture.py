"""The import graph of the project, read from the source (every import statement, module-level or inside a
function, and every module named by a string for ``importlib``): layers point down the pipeline, nothing
imports in a circle, and every function-local import says why it is local.

An AST walk rather than import-linter: no further dependency, and it sees what import-linter does not
(imports inside functions, and the command modules that ``cli.py`` loads by name).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("tiltsitl", "gcs", "bench")

# Lowest first: a module may import only modules of its own layer or a lower one (and never in a circle). The
# order is the README's pipeline ("What you get": mission file -> GCS -> SITL: setpoints -> controllers ->
# allocation -> actuators -> dynamics -> telemetry -> GCS -> log -> plots), each stage above the ones it takes
# its input from; README_PIPELINE ties the two (test_the_layers_follow_the_pipeline_the_readme_draws).
LAYERS = (
    ("tiltsitl.base",),                       # what every stage shares: layouts, parameters, geodesy, math
    ("tiltsitl.reference",),                  # the mission file and its reference trajectories
    ("tiltsitl.control",),                    # the ESO-PD controllers
    ("tiltsitl.allocation",),                 # control allocation
    ("tiltsitl.plant",),                      # actuators (tilt servos, motors), rigid-body dynamics, sensors
    ("tiltsitl.core",),                       # the compiled step: setpoint -> control -> allocation -> physics
    ("tiltsitl.mavlink",),                    # the wire: framing, messages, flight plan items, signing, ports
    ("tiltsitl.telemetry",),                  # telemetry from the core's rows, the .tlog log
    ("tiltsitl.analysis",),                   # metrics, plots, the report's figures
    ("tiltsitl.runner", "tiltsitl.sitl"),     # headless runs; the SITL: setpoints from MAVLink into the core
    ("tiltsitl.sweep",),                      # many vehicles at once
    ("tiltsitl.cli", "tiltsitl"),             # the command line
    ("gcs",),                                 # the ground station: fly, record, report, replay
    ("bench",),
)
# The README's pipeline words, in its order, and the package of each stage: along the pipeline from the
# controllers to the plots the layers rise (a stage imports the ones before it); the mission file lies below
# the SITL and the GCS that read it, and the GCS above every stage of the simulator.
README_PIPELINE = (("mission file", "tiltsitl.reference"), ("GCS", "gcs"), ("SITL", "tiltsitl.sitl"),
                   ("setpoints", "tiltsitl.sitl"), ("controllers", "tiltsitl.control"),
                   ("allocation", "tiltsitl.allocation"), ("tilt servos + motor speeds", "tiltsitl.plant"),
                   ("dynamics", "tiltsitl.plant"), ("telemetry", "tiltsitl.telemetry"), ("GCS", "gcs"),
                   ("`.tlog`", "tiltsitl.telemetry.tlog"), ("plots", "tiltsitl.analysis"))


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


MODULES = modules()


def layer_of(mod: str) -> int:
    best, rank = "", None
    for i, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            if (mod == prefix or mod.startswith(prefix + ".")) and len(prefix) > len(best):
                best, rank = prefix, i
    assert rank is not None, f"{mod} belongs to no layer: add it to LAYERS"
    return rank


def resolve(mod: str, is_pkg: bool, level: int, name: str | None) -> str:
    if level == 0:
        return name or ""
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    base = base[:len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def project_target(name: str) -> str | None:
    """The project module that importing ``name`` runs (the longest known prefix), or None."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def imports(mod: str, path: Path):
    """(target module, line, is_local) for every project import in ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    top_level = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        local = id(node) not in top_level and not _inside_type_checking(tree, node)
        if isinstance(node, ast.Import):
            for alias in node.names:
                if (t := project_target(alias.name)) is not None:
                    yield t, node.lineno, local
        elif isinstance(node, ast.ImportFrom):
            base = resolve(mod, is_pkg, node.level, node.module)
            for alias in node.names:
                t = project_target(f"{base}.{alias.name}")
                if t is None or t == project_target(base) and f"{base}.{alias.name}" not in MODULES:
                    t = project_target(base)
                if t is not None:
                    yield t, node.lineno, local
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in MODULES:
            yield node.value, node.lineno, False   # a module named for importlib (cli.py's commands)


def _inside_type_checking(tree, node) -> bool:
    return False


def graph() -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {m: set() for m in MODULES}
    for mod, path in MODULES.items():
        for target, _, _ in imports(mod, path):
            if target != mod:
                edges[mod].add(target)
    return edges


def test_the_layers_follow_the_pipeline_the_readme_draws():
    text = (ROOT / "README.md").read_text()
    drawn = " ".join(text.split("## What you get", 1)[1].split("\n\n")[1].split())
    at, positions = 0, []
    for words, _ in README_PIPELINE:
        at = drawn.find(words, at)
        assert at >= 0, f"the README's pipeline no longer says {words!r} after {positions[-1:]}"
        positions.append(at)
    stages = [layer_of(pkg) for _, pkg in README_PIPELINE]
    kernel = stages[README_PIPELINE.index(("controllers", "tiltsitl.control")):]
    without_gcs = [layer for (_, pkg), layer in zip(README_PIPELINE[4:], kernel) if pkg != "gcs"]
    assert without_gcs == sorted(without_gcs), "controllers -> allocation -> ... -> plots must rise in LAYERS"
    assert stages[0] < min(stages[2:]), "the mission file lies below the stages that read it"
    assert layer_of("gcs") > max(layer for (_, pkg), layer in zip(README_PIPELINE, stages) if pkg != "gcs")
    assert layer_of("tiltsitl.sitl") > layer_of("tiltsitl.core"), "the SITL drives the compiled step"


def test_the_vehicle_side_never_imports_the_ground_station_or_the_bench():
    bad = [(mod, t, line) for mod, path in MODULES.items() if mod.startswith("tiltsitl")
           for t, line, _ in imports(mod, path) if not t.startswith("tiltsitl")]
    assert bad == []


def test_every_import_points_down_the_layers():
    bad = [f"{MODULES[mod].relative_to(ROOT)}:{line} ({mod}, layer {layer_of(mod)}) imports {t} (layer {layer_of(t)})"
           for mod, path in MODULES.items() for t, line, _ in imports(mod, path)
           if t in upward(mod, [t])]
    assert bad == [], "\n".join(bad)


def cycles(edges: dict[str, set[str]]) -> list[str]:
    """Every import circle found by a depth-first walk of ``edges``, as "a -> b -> a"."""
    state: dict[str, int] = {}
    found = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for t in sorted(edges.get(m, ())):
            if state.get(t) == 1:
                found.append(" -> ".join(stack[stack.index(t):] + [m, t]) if t in stack else f"{m} -> {t}")
            elif t not in state:
                visit(t, stack + [m])
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m, [])
    return found


def upward(mod: str, targets) -> list[str]:
    """The imports of ``mod`` that point to a higher layer (a package's own parent excepted)."""
    return [t for t in targets if layer_of(t) > layer_of(mod) and not mod.startswith(t + ".")]


def test_no_import_cycle_between_the_projects_modules():
    found = cycles(graph())
    assert found == [], "\n".join(found)


def test_every_function_local_import_says_why():
    missing = []
    for mod, path in MODULES.items():
        lines = path.read_text().splitlines()
        for _, line, local in imports(mod, path):
            if local and "#" not in lines[line - 1] and not lines[line - 2].strip().startswith("#"):
                missing.append(f"{path.relative_to(ROOT)}:{line}: {lines[line - 1].strip()}")
    assert missing == [], "function-local imports without a reason beside them:\n" + "\n".join(sorted(set(missing)))


def test_the_checks_find_a_planted_cycle_and_a_planted_upward_import():
    # the checks above find nothing on the real tree; on these planted ones they must find something
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a -> b -> c -> a"]
    assert cycles({"a": {"b"}, "b": set()}) == []
    assert upward("tiltsitl.core", ["gcs.fly", "tiltsitl.base.math3d"]) == ["gcs.fly"]
    assert upward("tiltsitl.sitl.server", ["tiltsitl.sitl"]) == []
    assert resolve("tiltsitl.sitl.server", False, 2, "base") == "tiltsitl.base"


# gcs modules that load the simulator by design, and why
GCS_WITH_THE_SIMULATOR = {
    "gcs.demo": "runs the headless twins of its flights (tiltsitl.runner) and starts the SITL it flies",
    "gcs.compare": "flies the paper's cases headless with each controller for the demo report (tiltsitl.runner)",
}
COMPILED = ("tiltsitl.core", "tiltsitl.runner", "tiltsitl.control", "tiltsitl.allocation", "tiltsitl.sweep.batch")


def test_the_ground_station_loads_no_compiled_simulator_code():
    """A GCS needs the wire layer, not the kernel: every gcs module (flying, fleets, reporting, replaying, the
    flight plan files) loads neither the simulation core nor the headless runner, nor the controllers,
    allocation and sweep engine they compile (a fresh interpreter, so nothing else loaded them first; numba
    itself comes with the .tlog encoder). The exceptions say why (GCS_WITH_THE_SIMULATOR)."""
    gcs = sorted(m for m in MODULES if m.split(".")[0] == "gcs" and m not in GCS_WITH_THE_SIMULATOR)
    assert "gcs.fly" in gcs and "gcs.report" in gcs and "gcs.cli" in gcs
    code = (f"import sys, {', '.join(gcs)}; "
            f"print(sorted(m for m in {COMPILED!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out
