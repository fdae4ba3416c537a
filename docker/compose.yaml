# A simulated swarm: the world, three agents, a router and the ground station (the live view at
# http://127.0.0.1:8080/, USV_STATION_HTTP to move it), one container each, on the host's
# network (Zenoh over loopback). The router, the agents and the bridges run the boat's image
# (USV_IMAGE, `docker build --target boat`); the world, the station and the simulated sonars
# the shore's (USV_SHORE_IMAGE, `--target shore`). `docker compose -f docker/compose.yaml up --exit-code-from world`
# ends with the world's exit code (0 = mission succeeded) and its result in ./results/.
# Profile "autopilot": bridges to ArduPilot autopilots (SITL or real) instead of the world, as
# docs/sitl.md runs them: name the services so the world stays out,
#   docker compose --profile autopilot up router agent0 agent1 agent2 bridge0 bridge1 bridge2 \
#     sonar0 sonar1 sonar2
# with a swarm.json that has "lockstep": false (the sonars simulate the boats' sensors on SITL;
# a real boat's sensor process takes their place);
# USV_MAVLINK<i> defaults to SITL instance i's SERIAL0 (tcp 5760 + 10 i). The bridges end the
# mission by themselves (field rule, k_max, bridge.time_limit_s) and exit 0, so on-failure
# restarts only a bridge whose autopilot did not come up (exit 1).
x-usv: &usv
  image: ${USV_IMAGE:-usv-swarm:latest}
  network_mode: host
  volumes:
    - ${USV_CONFIG:-./swarm.json}:/config/swarm.json:ro
  healthcheck:
    test: ["CMD", "/opt/usv/bin/python", "-c", "import os; os.kill(1, 0)"]
    interval: 5s
    timeout: 3s
    retries: 3

x-shore: &shore
  <<: *usv
  image: ${USV_SHORE_IMAGE:-usv-swarm-shore:latest}

x-agent: &agent
  <<: *usv
  restart: on-failure:3
  depends_on:
    router:
      condition: service_healthy

services:
  router:
    <<: *usv
    command: ["router", "--listen", "tcp/127.0.0.1:7447"]
    restart: unless-stopped
  world:
    <<: *shore
    command: ["world", "--config", "/config/swarm.json"]
    restart: "no"
    volumes:
      - ${USV_CONFIG:-./swarm.json}:/config/swarm.json:ro
      - ${USV_RESULTS:-./results}:/results
    depends_on:
      router:
        condition: service_healthy
  agent0:
    <<: *agent
    command: ["agent", "--vehicle", "${USV_VEHICLE0:-0}", "--config", "/config/swarm.json"]
  agent1:
    <<: *agent
    command: ["agent", "--vehicle", "${USV_VEHICLE1:-1}", "--config", "/config/swarm.json"]
  agent2:
    <<: *agent
    command: ["agent", "--vehicle", "${USV_VEHICLE2:-2}", "--config", "/config/swarm.json"]
  station:
    <<: *shore
    command: ["station", "--config", "/config/swarm.json", "--http", "${USV_STATION_HTTP:-127.0.0.1:8080}"]
    restart: on-failure:3
    depends_on:
      router:
        condition: service_healthy
  bridge0:
    <<: *agent
    profiles: ["autopilot"]
    command: ["bridge", "--vehicle", "0", "--mavlink", "${USV_MAVLINK0:-tcp:127.0.0.1:5760}", "--config", "/config/swarm.json"]
  bridge1:
    <<: *agent
    profiles: ["autopilot"]
    command: ["bridge", "--vehicle", "1", "--mavlink", "${USV_MAVLINK1:-tcp:127.0.0.1:5770}", "--config", "/config/swarm.json"]
  bridge2:
    <<: *agent
    profiles: ["autopilot"]
    command: ["bridge", "--vehicle", "2", "--mavlink", "${USV_MAVLINK2:-tcp:127.0.0.1:5780}", "--config", "/config/swarm.json"]
  sonar0:
    <<: *shore
    profiles: ["autopilot"]
    restart: on-failure:3
    command: ["sonar", "--vehicle", "0", "--config", "/config/swarm.json"]
  sonar1:
    <<: *shore
    profiles: ["autopilot"]
    restart: on-failure:3
    command: ["sonar", "--vehicle", "1", "--config", "/config/swarm.json"]
  sonar2:
    <<: *shore
    profiles: ["autopilot"]
    restart: on-failure:3
    command: ["sonar", "--vehicle", "2", "--config", "/config/swarm.json"]
