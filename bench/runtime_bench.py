"""Runtime benchmark: the agent's tick, the bytes on the wire, the swarm size at 2 Hz.

Prints figures and the machine; never fails.

1. Agent tick at 100 x 100 (paper-c2 geometry), in-process, the agent's own code paths: map
   update from a scan, evidence fusion of two neighbours, observation, policy (the shipped ONNX
   model when present, else the lawnmower), p50 / p99 over many ticks.
2. Bytes on the wire per vehicle per step: a real 5-vehicle swarm on loopback (shared memory
   off), every message on ``usv/<mission>/**`` counted by a sniffer session, by kind.
3. Swarm size at 2 Hz: swarms of N agents with the world paced at 0.5 s per step; the achieved
   step period.
4. With ``--secure``: the wire figures of a secure swarm too (mTLS, access control, every map
   message signed), and the time to sign and to check one map message (``runtime.signing``).

    python bench/runtime_bench.py [--ticks 500] [--sizes 5,10,20] [--steps 30] [--secure] [--no-rate]
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import machine

from runtime.grid import allowed_mask
from runtime.mapstate import VehicleMap
from runtime.mission import scenario
from runtime.net import session
from runtime.observe import observe, pad_map
from runtime.policies import make_policy
from runtime.policies.base import Situation
from runtime.policies.onnx import DEFAULT_MODEL
from runtime.swarm_config import NetConfig, SwarmConfig
from sim_bridge.swarm import LocalSwarm


def pct(a: list[float]) -> str:
    ms = np.array(a) * 1e3
    return f"p50 {np.percentile(ms, 50):.3f} ms  p99 {np.percentile(ms, 99):.3f} ms"


def bench_tick(ticks: int) -> dict[str, list[float]]:
    mc = scenario("paper-c2", fusion="evidence")
    rng = np.random.default_rng(0)
    vm = VehicleMap(0, 5, mc.width, mc.height, "evidence", mc.sensor, mc.obs.r_s)
    others = [VehicleMap(j, 5, mc.width, mc.height, "evidence", mc.sensor, mc.obs.r_s) for j in (1, 2)]
    use_onnx = DEFAULT_MODEL.is_file()
    policy = make_policy("ddqn") if use_onnx else make_policy("lawnmower")
    if use_onnx:  # the shipped model's observation layout (with or without the global summary)
        mc = mc.replace(obs=policy.spec)
    pad = mc.obs.pad
    inside_p = pad_map(mc.water, pad, False)
    times: dict[str, list[float]] = collections.defaultdict(list)
    x, y, h = 50, 50, 0
    n_disc = len(vm.disc_dx)
    for k in range(ticks):
        z = rng.random(n_disc) < 0.3
        t0 = time.perf_counter()
        vm.sense(x, y, z, mc.obs.r_o, np.zeros(25, dtype=bool))
        t1 = time.perf_counter()
        for o in others:
            o.sense(x + 3, y, z, mc.obs.r_o, np.zeros(25, dtype=bool))
        t2 = time.perf_counter()
        vm.fuse_evidence({1: others[0].own, 2: others[1].own})
        t3 = time.perf_counter()
        pos = np.array([[x, y]])
        head = np.array([h])
        mask = allowed_mask(pos, head, mc.width, mc.height)
        swarm = np.array([[x, y], [x + 3, y], [x, y + 4], [0, 0], [99, 99]])
        belief_p = pad_map(vm.logodds[None], pad, 0.0)
        obs = observe(
            belief_p,
            inside_p,
            pad_map(vm.obstacles, pad, True),
            pos,
            head,
            (swarm - pos)[None],
            np.array([[False, True, True, True, True]]),
            mc.obs,
            mc.sensor,
            shape=(mc.width, mc.height),
            progress=np.array([k / mc.k_max]),
        )
        t4 = time.perf_counter()
        s = Situation(
            pos=pos,
            heading=head,
            mask=mask,
            vehicle=np.array([0]),
            step=np.array([k]),
            swarm_pos=swarm[None],
            swarm_known=np.ones((1, 5), dtype=bool),
            belief_p=belief_p,
            inside_p=inside_p,
            shape=(mc.width, mc.height),
            spec=mc.obs,
            sensor=mc.sensor,
            rngs=[rng],
            observation=lambda obs=obs: obs,
        )
        a = int(policy.act(s)[0])
        t5 = time.perf_counter()
        times["map update"].append(t1 - t0)
        times["fusion (2 neighbours)"].append(t3 - t2)
        times["observation"].append(t4 - t3)
        times["policy " + ("(ONNX)" if use_onnx else "(lawnmower; no model shipped)")].append(t5 - t4)
        times["tick total"].append((t1 - t0) + (t5 - t2))
        h = a
        x = int(np.clip(x + (1 if a in (0, 1, 7) else -1 if a in (3, 4, 5) else 0), 10, 90))
        y = int(np.clip(y + (1 if a in (5, 6, 7) else -1 if a in (1, 2, 3) else 0), 10, 90))
    return times


def bench_signing(n: int = 2000) -> dict:
    """Median microseconds to sign and to check a paper-c2 keyframe and a one-scan delta."""
    from runtime import codec
    from runtime.pki import make_keys, tls_paths
    from runtime.signing import for_vehicle

    with tempfile.TemporaryDirectory() as tmp:
        k = Path(tmp)
        make_keys(k, 1)
        net = NetConfig(**tls_paths(k))
        signer, keyring = for_vehicle(net, 0, 1)
    counts = np.zeros((2, 100, 100), dtype=np.int64)
    counts[:, 40:60, 40:60] = 3
    cells = np.arange(150) * 7
    msgs = {
        "keyframe": codec.encode_map(1, 0, 1, 5, codec.MapKind.COUNTS, counts, 7),
        "delta": codec.encode_delta(
            1, 0, 2, 6, codec.MapKind.COUNTS, (100, 100), 5, cells, np.ones((2, 150)), 7
        ),
    }
    out = {}
    for name, m in msgs.items():
        signed, t_sign, t_check = signer(m), [], []
        for _ in range(n):
            t0 = time.perf_counter()
            signer(m)
            t1 = time.perf_counter()
            keyring.verify(0, signed)
            t_check.append(time.perf_counter() - t1)
            t_sign.append(t1 - t0)
        out[name] = {
            "bytes": len(m),
            "signed_bytes": len(signed),
            "sign_us": float(np.median(t_sign) * 1e6),
            "check_us": float(np.median(t_check) * 1e6),
        }
    return out


def bench_wire(steps: int, secure: bool = False) -> dict:
    cfg = SwarmConfig(
        mission="wire",
        scenario="paper-c2",
        policy="lawnmower",
        overrides={"fusion": "evidence", "k_max": steps},
    )
    counts: dict[str, int] = collections.Counter()
    msgs: dict[str, int] = collections.Counter()
    lock = threading.Lock()

    def on(sample) -> None:
        key = str(sample.key_expr)
        kind = "map delta" if key.endswith("map/delta") else key.rsplit("/", 1)[1]
        with lock:
            counts[kind] += len(sample.payload.to_bytes())
            msgs[kind] += 1

    with tempfile.TemporaryDirectory() as tmp, LocalSwarm(cfg, Path(tmp), secure=secure) as sw:
        if secure:  # the sniffer is the ground station: it may read everything
            net = NetConfig(**json.loads(sw.agent_cfg.read_text())["net"])
        else:
            net = NetConfig(mode="peer", connect=[sw.endpoint])
        with session(net, name="station") as s:
            sub = s.declare_subscriber(f"usv/{cfg.mission}/**", on)
            res = sw.follow()
            del sub
    n, k = 5, max(res["steps"], 1)
    return {
        "steps": k,
        "bytes_per_vehicle_step": {kk: v / (n * k) for kk, v in counts.items()},
        "messages": dict(msgs),
    }


def bench_rate(sizes: list[int], steps: int) -> list[dict]:
    rows = []
    for n in sizes:
        cfg = SwarmConfig(
            mission=f"rate{n}",
            scenario="paper-c2",
            vehicles=n,
            policy="lawnmower",
            step_period=0.5,
            start_timeout=120,
            overrides={"fusion": "evidence", "k_max": steps, "protocol": "field"},
        )
        stamps: list[tuple[int, float]] = []
        with tempfile.TemporaryDirectory() as tmp, LocalSwarm(cfg, Path(tmp)) as sw:
            res = sw.follow(lambda k, stamps=stamps: stamps.append((k, time.monotonic())))
        (k0, t0), (k1, t1) = stamps[0], stamps[-1]
        period = (t1 - t0) / max(k1 - k0, 1)
        rows.append({"vehicles": n, "steps": res["steps"], "period_s": period, "keeps_2hz": period <= 0.51})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=500)
    ap.add_argument("--wire-steps", type=int, default=200)
    ap.add_argument("--sizes", default="5,10,20")
    ap.add_argument("--steps", type=int, default=30, help="steps per 2 Hz run")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--secure", action="store_true", help="also a secure swarm's wire, and signing costs")
    ap.add_argument("--no-rate", action="store_true", help="skip the 2 Hz swarm-size runs")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    report: dict = {"machine": machine()}
    times = bench_tick(args.ticks)
    print(f"agent tick, 100 x 100, evidence fusion, {args.ticks} ticks:")
    for name, t in times.items():
        print(f"  {name:45s} {pct(t)}")
    report["tick_ms"] = {
        k: {"p50": float(np.percentile(v, 50) * 1e3), "p99": float(np.percentile(v, 99) * 1e3)}
        for k, v in times.items()
    }
    for secure in (False, True) if args.secure else (False,):
        wire = bench_wire(args.wire_steps, secure)
        bpv = wire["bytes_per_vehicle_step"]
        mode = "secure: mTLS, access control, signed maps" if secure else "plain"
        print(
            f"bytes on the wire per vehicle per step (paper-c2, 5 vehicles, evidence, lawnmower, {wire['steps']} steps, "
            f"shared memory off, {mode}):"
        )
        for kind, b in sorted(bpv.items()):
            print(f"  {kind:12s} {b:8.1f} B")
        print(
            f"  map traffic (keyframes + deltas): {bpv.get('map', 0) + bpv.get('map delta', 0):.1f} B per vehicle per step"
        )
        report["wire_secure" if secure else "wire"] = wire
    if args.secure:
        sig = bench_signing()
        print("signing one map message (ECDSA P-256, median of 2000):")
        for name, r in sig.items():
            print(
                f"  {name:9s} {r['bytes']:6d} B -> {r['signed_bytes']:6d} B signed; sign {r['sign_us']:.1f} us, check {r['check_us']:.1f} us"
            )
        report["signing"] = sig
    rates = [] if args.no_rate else bench_rate([int(x) for x in args.sizes.split(",")], args.steps)
    if rates:
        print(f"2 Hz pacing (world step_period 0.5 s), {args.steps} steps each:")
    for r in rates:
        print(
            f"  {r['vehicles']:3d} vehicles: {r['period_s']:.3f} s per step -> {'keeps' if r['keeps_2hz'] else 'misses'} 2 Hz"
        )
    report["rate"] = rates
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2, default=float))


if __name__ == "__main__":
    main()
