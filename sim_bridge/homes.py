"""Where each SITL boat should start: the scenario episode's start cells as SITL home locations.

The bridge takes a boat's starting cell from its real position, so SITL boats that all start at
SITL's default home (CMAC, which is also the default mission origin) would all start in cell
(0, 0). Giving instance ``v`` the home of the episode's start cell of vehicle ``v`` (and its start
heading as the yaw) starts every boat in its own cell, where the lock-step simulator starts it.

    usv-swarm homes --config swarm.json
    # prints one line per vehicle: HOME_LOC=lat,lon,0,yaw (start.sh's variable; sim_vehicle.py -l)
"""

from __future__ import annotations

from runtime.mission import episode_generator
from runtime.swarm_config import SwarmConfig
from sim_bridge.mavlink.geo import mission_geo
from sim_bridge.world_model import sample_world


def episode_truth(cfg: SwarmConfig):
    """``cfg``'s episode as the lock-step simulator and the simulated sonar (``usv-swarm sonar``)
    draw it: start cells, headings, targets, obstacles."""
    mc = cfg.mission_config()
    return sample_world(mc, episode_generator(mc.name, cfg.episode))


def sonar_targets(cfg: SwarmConfig) -> list[int]:
    """The flat cells ``y * W + x`` of the targets the simulated sonar (``usv-swarm sonar``) answers to."""
    w = cfg.mission_config().width
    return sorted(int(y) * w + int(x) for x, y in episode_truth(cfg).targets)


def homes(cfg: SwarmConfig) -> list[tuple[float, float, float]]:
    """(lat, lon, yaw degrees) of every vehicle's start cell in ``cfg``'s episode."""
    truth = episode_truth(cfg)
    b = cfg.bridge
    geo = mission_geo(b, cfg.mission_config())
    out = []
    for (x, y), h in zip(truth.starts, truth.headings, strict=True):
        lat, lon = geo.to_latlon(int(x), int(y))
        out.append((lat, lon, (geo.bearing_deg - 45.0 * int(h)) % 360))  # grid heading 0 = +x, ccw
    return out


def home_loc(home: tuple[float, float, float]) -> str:
    """start.sh's ``HOME_LOC`` (and sim_vehicle.py's ``-l``): lat,lon,alt,yaw."""
    return f"{home[0]:.7f},{home[1]:.7f},0,{home[2]:.0f}"
