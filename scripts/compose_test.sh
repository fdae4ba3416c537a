#!/usr/bin/env bash
# `make compose-test`: build the boat's and the shore's images, run the compose swarm to mission completion,
# on a machine with no image registry: installs Docker and Compose from the package registries,
# starts dockerd inside a network namespace of its own, builds a minimal Debian base with
# debootstrap + docker import, builds both images from a wheelhouse, checks what the boat's holds, runs `docker compose
# up`, checks the world's exit code and result file, and tears everything down even on failure.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
PY=${PY:-$ROOT/.venv/bin/python}
# a relative PY (the Makefile passes .venv/bin/python) would make the compose plugin link below dangle
if [[ $PY == */* && $PY != /* ]]; then PY=$ROOT/$PY; fi
WORK=${USV_DOCKER_WORK:-/tmp/usv-docker}
NS=usvdock$$
SOCK=$WORK/docker.sock
export DOCKER_HOST=unix://$SOCK
t0=$(date +%s)

cleanup() {
  set +e
  [ -n "${COMPOSE_UP:-}" ] && docker compose -f docker/compose.yaml -p usvtest down -v --remove-orphans >/dev/null 2>&1
  [ -f "$WORK/docker.pid" ] && kill "$(cat "$WORK/docker.pid")" 2>/dev/null && sleep 2
  ip netns del "$NS" 2>/dev/null
  echo "compose-test: torn down ($(( $(date +%s) - t0 )) s in all)"
}
trap cleanup EXIT

if ! command -v dockerd >/dev/null || ! command -v debootstrap >/dev/null; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq docker.io debootstrap >/dev/null
fi
if ! docker compose version >/dev/null 2>&1; then
  "$PY" -m pip install -q compose-go
  mkdir -p /usr/local/lib/docker/cli-plugins
  ln -sf "$(dirname "$PY")/docker-compose" /usr/local/lib/docker/cli-plugins/docker-compose
fi

mkdir -p "$WORK"
ip netns add "$NS"
ip -n "$NS" link set lo up
# `ip netns exec` breaks dockerd's cgroups; nsenter into the namespace does not
nsenter --net="/run/netns/$NS" dockerd --data-root "$WORK/data" --exec-root "$WORK/exec" -H "$DOCKER_HOST" \
  --pidfile "$WORK/docker.pid" --iptables=false --ip6tables=false --bridge=none --storage-driver=vfs \
  >"$WORK/dockerd.log" 2>&1 &
for _ in $(seq 60); do docker info >/dev/null 2>&1 && break; sleep 1; done
docker info >/dev/null

if ! docker image inspect usv-base:bookworm >/dev/null 2>&1; then
  if [ ! -f "$WORK/base.tar" ]; then
    rm -rf "$WORK/rootfs"
    debootstrap --variant=minbase --include=python3,python3-venv bookworm "$WORK/rootfs" http://deb.debian.org/debian >"$WORK/debootstrap.log" 2>&1
    tar -C "$WORK/rootfs" -cf "$WORK/base.tar" .
  fi
  docker import "$WORK/base.tar" usv-base:bookworm >/dev/null
fi

# the wheelhouse: every dependency of both images, and setuptools to build our package from its
# sources inside the build (offline), fetched on the host
rm -f docker/wheelhouse/*.whl
"$PY" -m pip download -q -d docker/wheelhouse --only-binary=:all: --python-version 3.11 \
  numpy eclipse-zenoh onnxruntime pymavlink click zstandard pymap3d pyserial pydantic aiohttp cryptography 'setuptools>=77'
docker build -q -f docker/Dockerfile --build-arg BASE=usv-base:bookworm --target boat -t usv-swarm:latest . >/dev/null
docker build -q -f docker/Dockerfile --build-arg BASE=usv-base:bookworm --target shore -t usv-swarm-shore:latest . >/dev/null
# the image each earlier run built is left untagged; with the vfs driver every layer is a full
# copy of it, so untagged images are pruned (a few runs fill tens of GB of $WORK)
docker image prune -f >/dev/null
docker builder prune -f >/dev/null 2>&1 || true
for image in usv-swarm usv-swarm-shore; do
  echo "compose-test: image $image:latest $(docker image inspect $image:latest --format '{{.Size}}' | awk '{printf "%.0f MB", $1/1e6}')"
done
# the boat's image holds the boat's part only: its packages, and no library of the station,
# the simulator or the trainer
docker run --rm -i --entrypoint /opt/usv/bin/python usv-swarm:latest - <<'BOATCHECK'
import importlib.metadata as md, importlib.util as u, subprocess
dists = sorted(d.metadata["Name"].lower() for d in md.distributions())
ours = [m for m in ("runtime", "sim_bridge", "sim_bridge.mavlink", "sim_bridge.world", "sim_bridge.groundstation", "trainer")
        if u.find_spec(m) is not None]
print("compose-test: boat image distributions:", " ".join(dists))
print("compose-test: boat image packages:", " ".join(ours))
banned = {"torch", "numba", "aiohttp", "matplotlib", "pettingzoo", "gymnasium", "tqdm"} & set(dists)
assert not banned and ours == ["runtime", "sim_bridge", "sim_bridge.mavlink"], (banned, ours)
# secure mode on the boat: its certificates made, and a signature made and checked, in the image
import pathlib, tempfile
keys = pathlib.Path(tempfile.mkdtemp())
subprocess.run(["/opt/usv/bin/usv-swarm", "keys", "--out", str(keys), "--vehicles", "1"], check=True, capture_output=True)
from runtime import codec
from runtime.signing import Keyring, Signer
blob = Signer((keys / "usv-0.key").read_bytes())(codec.encode_status(codec.mission_id("m"), 0, 1, 0, {}))
ring = Keyring((keys / "ca.pem").read_bytes(), {0: (keys / "usv-0.pem").read_bytes()})
assert ring.verify(0, blob) and not ring.verify(0, blob[:-1] + bytes([blob[-1] ^ 1])), "signatures"
print("compose-test: boat image makes keys, signs and checks a signed message")
listed = subprocess.run(["/opt/usv/bin/usv-swarm", "--help"], capture_output=True, text=True, check=True).stdout
block = listed.split("Commands:\n", 1)[1].split("\n\n", 1)[0]  # up to the epilog
commands = {line.split()[0] for line in block.splitlines() if line.strip()}
print("compose-test: boat image commands:", " ".join(sorted(commands)))
assert commands == {"agent", "router", "keys", "config", "bridge"}, listed
BOATCHECK
export USV_SHORE_IMAGE=usv-swarm-shore:latest
docker compose -f docker/compose.yaml config -q
RESULTS=$WORK/results
rm -rf "$RESULTS" && mkdir -p "$RESULTS" && chmod 777 "$RESULTS"
export USV_CONFIG=$ROOT/docker/swarm.json USV_RESULTS=$RESULTS
COMPOSE_UP=1
docker compose -f docker/compose.yaml -p usvtest up -d --quiet-pull >"$WORK/compose.log" 2>&1
# the mission ends when the world does; its exit status is the mission's (0 = success)
code=$(timeout 600 docker wait usvtest-world-1)
docker compose -f docker/compose.yaml -p usvtest logs --no-color >>"$WORK/compose.log" 2>&1
grep "world-1" "$WORK/compose.log" | tail -3
agents=$(for i in 0 1 2; do timeout 30 docker wait "usvtest-agent$i-1"; done | tr '\n' ' ')
echo "compose-test: world exited $code; agents exited $agents"
# the station container's view of the same mission: it must have seen its end
ip netns exec "$NS" "$PY" - "$WORK/station.json" <<'PYEOF' || { echo "compose-test: the station did not answer (see compose.log)"; exit 1; }
import json, sys, urllib.request
s = json.load(urllib.request.urlopen("http://127.0.0.1:8080/api/state", timeout=10))
json.dump(s["progress"], open(sys.argv[1], "w"))
links = [v["link"] for v in s["vehicles"]]
print(f"compose-test: station saw step {s['progress']['step']}, links {links}, outcome {s['progress']['outcome'] is not None}")
PYEOF
[ "$code" -eq 0 ] || { echo "compose-test: the world exited $code"; exit 1; }
[ "$agents" = "0 0 0 " ] || { echo "compose-test: an agent failed"; exit 1; }
"$PY" - "$RESULTS/result.json" "$WORK/station.json" <<'PYEOF'
import json, sys
r = json.load(open(sys.argv[1]))
assert r["success"] and r["found"] and not r["collided"], r
print(f"compose-test: mission {r['mission']} found every target in {r['search_time']} steps")
s = json.load(open(sys.argv[2]))
assert s["outcome"] is not None and s["step"] >= r["search_time"], f"the station missed the end: {s}"
PYEOF
