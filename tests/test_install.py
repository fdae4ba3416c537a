"""The installs a new user makes: a wheel carries the shipped models; the runtime needs no torch."""

import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


def test_the_runtime_install_leaves_torch_to_the_train_extra():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    runtime, extras = project["dependencies"], project["optional-dependencies"]
    assert not any(d.startswith("torch") for d in runtime + extras["sim"]), "make demo would install torch"
    assert any(d.startswith("torch") for d in extras["train"])
    assert any(d.startswith("pyserial") for d in runtime), "serial MAVLink links (/dev/ttyUSB0) need pyserial"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(out),
            str(ROOT),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if r.returncode != 0:
        pytest.fail(f"pip wheel failed: {r.stderr[-2000:]}")
    (whl,) = out.glob("usv_swarm-*.whl")
    return whl


def test_an_installed_wheel_plays_the_shipped_model_without_torch(wheel, tmp_path):
    names = zipfile.ZipFile(wheel).namelist()
    assert "runtime/models/ddqn.onnx" in names and "runtime/models/ddqn-local.onnx" in names
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)  # what pip puts in site-packages
    code = """
import sys
from usv_swarm.cli import main
try:
    main(["sim", "--scenario", "paper-c2", "--policy", "ddqn", "--png", "ep.png", "--json", "ep.json"])
except SystemExit as exc:
    assert exc.code in (0, 3), exc.code
assert "torch" not in sys.modules, "torch was imported"
"""
    env = {**os.environ, "PYTHONPATH": str(site)}
    env.pop("USV_SWARM_MODEL", None)
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env
    )
    assert r.returncode == 0, r.stderr
    assert f"model {site / 'runtime' / 'models' / 'ddqn.onnx'}" in r.stdout, r.stdout


def test_a_serial_device_is_a_mavlink_link():
    from pymavlink import mavutil

    master, slave = os.openpty()  # a pseudo-terminal: a serial device, as /dev/ttyUSB0 is
    try:
        link = mavutil.mavlink_connection(os.ttyname(slave), baud=57600)
        try:
            sender = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            hb = sender.heartbeat_encode(
                mavutil.mavlink.MAV_TYPE_SURFACE_BOAT, mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0
            )
            os.write(master, hb.pack(sender))
            msg = link.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
            assert msg is not None and msg.type == mavutil.mavlink.MAV_TYPE_SURFACE_BOAT
        finally:
            link.close()
    finally:
        os.close(master)
        os.close(slave)


def test_the_demo_swarm_runs_where_torch_cannot_be_imported(tmp_path):
    blocker = tmp_path / "no_torch" / "torch"
    blocker.mkdir(parents=True)
    (blocker / "__init__.py").write_text("raise ImportError('torch is not part of the runtime install')\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(blocker.parent), str(ROOT)])}
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "usv_swarm",
            "swarm",
            "--scenario",
            "small",
            "--vehicles",
            "2",
            "--policy",
            "ddqn",
            "--out",
            str(tmp_path / "demo"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    logs = "".join(p.read_text() for p in (tmp_path / "demo").glob("*.log"))
    assert r.returncode in (0, 3), r.stderr + logs
    assert "torch" not in r.stderr + logs and (tmp_path / "demo" / "result.json").exists()
