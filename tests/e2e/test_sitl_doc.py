"""docs/sitl.md, section 2, as a reader runs it: the test takes the script block the page marks
(``<!-- sitl-script ... -->``), runs it with bash in a fresh folder against the bundled SITL,
with other SITL instance numbers and another router port where the defaults are taken, and
checks what the page says tells a reader it worked. So the page and the test cannot drift
apart: a command that stops working on the page fails here."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from sim_bridge.swarm import free_port
from tests.e2e.sitl_harness import ROOT, _free, pid_alive, sitl_dir

FOLDER = sitl_dir()
pytestmark = pytest.mark.skipif(
    FOLDER is None, reason="no ArduPilot SITL bundle at $USV_SITL_DIR or <repo>/../shared/sitl"
)
MARK = "<!-- sitl-script"


def page_script() -> str:
    text = (ROOT / "docs" / "sitl.md").read_text()
    after = text[text.index(MARK) :]
    m = re.search(r"```sh\n(.*?)\n```", after, re.S)
    assert m, "docs/sitl.md has no sh block after its sitl-script mark"
    return m.group(1)


def free_run(n: int, first: int = 40) -> int:
    """The first of ``n`` consecutive SITL instances whose ports are all free."""
    import socket

    def ok(i: int) -> bool:
        tcp = [5760 + 10 * i, 5762 + 10 * i, 5763 + 10 * i]
        return all(_free(p, socket.SOCK_STREAM) for p in tcp) and _free(5501 + 10 * i, socket.SOCK_DGRAM)

    i = first
    while not all(ok(i + k) for k in range(n)):
        i += 1
    return i


def test_the_pages_script_runs_a_search_on_sitl_boats_and_cleans_up(tmp_path):
    script = tmp_path / "sitl.sh"
    script.write_text(page_script())
    env = {
        **os.environ,
        "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}",
        "USV_SITL_DIR": str(FOLDER),
        "SITL_FIRST": str(free_run(3)),
        "ROUTER_PORT": str(free_port()),
    }
    r = subprocess.run(
        ["bash", str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=420
    )
    run = tmp_path / "sitl-run"
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-1200:]}" for p in sorted(run.glob("*.log")))
    assert r.returncode == 0, f"{r.stdout[-2000:]}\n{r.stderr[-2000:]}\n{logs}"
    assert "bridges, agents and sonars: all exited 0" in r.stdout
    assert r.stdout.count("mission over (field rule)") == 3, r.stdout
    # what the page says to compare: the declared cells against homes.txt's targets
    targets = {int(c) for c in (run / "homes.txt").read_text().split("targets:")[1].split()}
    ends = [
        json.loads((run / f"bridge{i}.log").read_text().strip().splitlines()[-1].split("scans: ", 1)[1])
        for i in range(3)
    ]
    # the bridge that ended it holds the complete map; one that ended on its word may be a scan short
    assert any(e["complete"] and set(e["declared"]) == targets for e in ends), (ends, targets)
    # a cooperative search: every agent fused another's map
    for i in range(3):
        status = json.loads((run / f"agent{i}.log").read_text().split(": status ", 1)[1].splitlines()[0])
        assert sum(status["fusions"].values()) > 0, status
    # the teardown left nothing: no SITL, no work folder, no router
    for line in (run / "sitls.txt").read_text().splitlines():
        parts = line.split()
        assert not pid_alive(int(parts[1])) and not Path(parts[-1]).exists(), line
