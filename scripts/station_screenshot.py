"""The README's picture of the station: a real swarm (world + agents over Zenoh), the station,
and headless chromium taking the page's screenshot mid-search.

    python scripts/station_screenshot.py --out docs/img/station.png
    python scripts/station_screenshot.py --mission examples/bay.geojson --policy finish --episode 0 --at-step 200 --out docs/img/station_bay.png
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
import threading
from pathlib import Path

from runtime.swarm_config import SwarmConfig
from sim_bridge.groundstation.cdp import Browser
from sim_bridge.swarm import LocalSwarm, free_port


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/img/station.png"))
    ap.add_argument("--scenario", default="paper-c2")
    ap.add_argument("--mission", default=None, help="A chart mission instead (docs/missions.md).")
    ap.add_argument("--policy", default="lawnmower")
    ap.add_argument("--episode", type=int, default=24)
    ap.add_argument("--at-step", type=int, default=120, help="Take the picture once the world is here.")
    ap.add_argument(
        "--protocol", default="field", help="The mission's protocol (field: the swarm decides when done)."
    )
    a = ap.parse_args()
    area = ""
    if a.mission:
        from sim_bridge.chart import area_file

        area = area_file(a.mission, tempfile.mkdtemp())
    cfg = SwarmConfig(
        mission="demo",
        scenario=a.scenario,
        area=area,
        policy=a.policy,
        episode=a.episode,
        step_period=0.1,
        overrides={"fusion": "evidence", "protocol": a.protocol},
    )
    addr = f"127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory() as tmp, LocalSwarm(cfg, Path(tmp), station=addr) as sw:

        def follow() -> None:
            # the swarm is stopped mid-mission once the picture is taken: the world ends unfinished
            with contextlib.suppress(RuntimeError):
                sw.follow()

        threading.Thread(target=follow, daemon=True).start()
        with Browser(f"http://{addr}/", width=1200, height=760) as b:
            step = b.wait_for(f"Number(document.getElementById('step').dataset.step) >= {a.at_step}", 300)
            if not step:
                raise SystemExit(f"the world never reached step {a.at_step}")
            a.out.parent.mkdir(parents=True, exist_ok=True)
            a.out.write_bytes(b.screenshot())
    print(
        f"{a.out}: the station at step >= {a.at_step} of {a.mission or a.scenario} episode {a.episode} ({a.policy})"
    )


if __name__ == "__main__":
    main()
