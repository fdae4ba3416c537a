"""The import arrows run one way, trainer -> sim_bridge -> runtime; the boat's part (pyproject's
``boat-packages``: runtime/ and sim_bridge/mavlink/, what the boat's docker image installs and
a vehicle's computer runs) has no arrow to the simulator, the trainer or the station, nor to
their libraries; and no module grows past what one reader holds in mind."""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ABOVE = {
    "runtime": {"sim_bridge", "trainer", "usv_swarm"},
    "sim_bridge": {"trainer", "usv_swarm"},
    "trainer": {"usv_swarm"},
}


BOAT = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["usv-swarm"]["boat-packages"]
NOT_ON_A_BOAT = {"trainer", "torch", "numba", "aiohttp", "matplotlib", "pettingzoo", "gymnasium", "tqdm"}
"""Libraries of the trainer, the simulator and the station: the boat's image has none of them."""


def imported_modules(path: Path) -> set[str]:
    """Every module a module imports, lazy imports inside functions included."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def imported_packages(path: Path) -> set[str]:
    """Top-level package of every import in a module."""
    return {name.split(".")[0] for name in imported_modules(path)}


def boat_files() -> list[Path]:
    """The modules of the boat's packages (each package's own folder, not its subpackages);
    of ``sim_bridge`` (on the boat, the home of its ``mavlink`` subpackage) only its
    ``__init__.py``, the one file of it the boat's image copies (docker/Dockerfile)."""
    return [
        p
        for package in BOAT
        if (ROOT / package.replace(".", "/")).is_dir()
        for p in (ROOT / package.replace(".", "/")).glob("*.py")
        if package != "sim_bridge" or p.name == "__init__.py"
    ]


def test_the_boats_image_copies_the_boats_part_only() -> None:
    text = (ROOT / "docker" / "Dockerfile").read_text()
    stage = text[text.index("AS build-boat") : text.index("FROM", text.index("AS build-boat"))]
    copied = {line.split()[1] for line in stage.splitlines() if line.startswith("COPY ")}
    assert copied == {
        "docker/wheelhouse/",
        "pyproject.toml",
        "runtime",
        "sim_bridge/__init__.py",
        "sim_bridge/mavlink",
        "usv_swarm",
        "models",
    }


def off_the_boat(name: str) -> bool:
    """An import the boat cannot make: a library it lacks, or a package of ours it does not hold."""
    top = name.split(".")[0]
    ours = top in {"runtime", "sim_bridge", "trainer", "usv_swarm"}
    return top in NOT_ON_A_BOAT or (
        ours
        and not any(name == b or name.startswith(f"{b}.") for b in BOAT if b != "sim_bridge")
        and name != "sim_bridge"
    )


@pytest.mark.parametrize("package", sorted(ABOVE))
def test_no_package_imports_one_above_it(package: str) -> None:
    bad = {
        str(p.relative_to(ROOT)): sorted(imported_packages(p) & ABOVE[package])
        for p in (ROOT / package).rglob("*.py")
    }
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_boats_part_imports_nothing_it_does_not_carry() -> None:
    files = boat_files()
    assert {"agent.py", "bridge.py", "cli.py", "codec.py", "lawnmower.py"} <= {p.name for p in files}
    bad = {str(p.relative_to(ROOT)): sorted(filter(off_the_boat, imported_modules(p))) for p in files}
    assert {k: v for k, v in bad.items() if v} == {}


def test_an_import_off_the_boat_is_seen() -> None:
    assert off_the_boat("sim_bridge.world_model") and off_the_boat("sim_bridge.groundstation.server")
    assert off_the_boat("torch") and off_the_boat("trainer.ddqn") and off_the_boat("aiohttp.web")
    assert not off_the_boat("sim_bridge.mavlink.link") and not off_the_boat("runtime.policies.onnx")
    assert not off_the_boat("numpy") and not off_the_boat("zenoh")


def test_a_boat_process_loads_only_the_boats_part() -> None:
    """What ``usv-swarm agent`` and ``usv-swarm bridge`` really load: their modules, their
    subcommands' help, and nothing of the simulator, the trainer or the station."""
    probe = (
        "import sys\n"
        "import runtime.agent, sim_bridge.mavlink.bridge\n"
        "from usv_swarm.cli import main\n"
        "for args in (['agent', '--help'], ['bridge', '--help']):\n"
        "    try:\n"
        "        main(args)\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print(' '.join(sorted(sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=ROOT)
    loaded = out.stdout.split("\n")[-2].split()
    assert "runtime.agent" in loaded and "sim_bridge.mavlink.bridge" in loaded
    assert sorted(m for m in loaded if off_the_boat(m)) == []


def test_an_upward_import_is_seen(tmp_path: Path) -> None:
    probe = tmp_path / "m.py"
    probe.write_text("def f():\n    from sim_bridge.world import World\n    import trainer.ddqn\n")
    assert imported_packages(probe) == {"sim_bridge", "trainer"}


def test_modules_stay_small() -> None:
    sizes = {
        str(p.relative_to(ROOT)): len(p.read_text().splitlines())
        for package in (*ABOVE, "usv_swarm")
        for p in (ROOT / package).rglob("*.py")
    }
    assert {k: n for k, n in sizes.items() if n > 450} == {}


def test_the_results_page_stays_a_page() -> None:
    text = (ROOT / "docs" / "results.md").read_text()
    assert len(text.splitlines()) <= 350 and text.index("## Summary") < text.index("\n## ", 12)


def module_imports(path: Path) -> set[str]:
    """Modules of ours a module imports when it loads (top level, outside ``TYPE_CHECKING``)."""
    names: set[str] = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
    return {n for n in names if n.split(".")[0] in ABOVE or n.split(".")[0] == "usv_swarm"}


def test_no_import_circles() -> None:
    files = {
        ".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__"): p
        for package in (*ABOVE, "usv_swarm")
        for p in (ROOT / package).rglob("*.py")
    }
    graph = {m: {n for n in module_imports(p) if n in files and n != m} for m, p in files.items()}
    state: dict[str, int] = {}  # 1 on the path, 2 done

    def circle_from(m: str, path: list[str]) -> list[str] | None:
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return [*path, m, n]
            if n not in state and (found := circle_from(n, [*path, m])):
                return found
        state[m] = 2
        return None

    circles = [c for m in sorted(graph) if m not in state and (c := circle_from(m, []))]
    assert circles == []
