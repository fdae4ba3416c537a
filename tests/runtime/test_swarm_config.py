import json

import pytest

from runtime.swarm_config import NetConfig, SwarmConfig, load


def _load(tmp_path, data):
    p = tmp_path / "c.json"
    p.write_text(json.dumps(data))
    return load(p)


@pytest.mark.parametrize(
    "data,message",
    [
        ({"vehicles": "five"}, "vehicles: expected a valid integer, got 'five'"),
        (
            {"overrides": {"fusoin": "evidence"}},
            "overrides.fusoin: unknown scenario field (did you mean 'fusion'?)",
        ),
        ({"overrides": {"k_max": "200"}}, "overrides.k_max: expected a valid integer, got '200'"),
        ({"overrides": ["k_max"]}, "overrides: expected an object"),
        ({"net": ["tcp/127.0.0.1:7447"]}, "net: expected an object"),
        ({"net": {"lease_ms": 50}}, "net.lease_ms must be >= 100"),
        ({"net": {"connect": "tcp/127.0.0.1:7447"}}, "net.connect: expected a valid array"),
        ({"bridge": {"cell_m": "ten"}}, "bridge.cell_m: expected a valid number, got 'ten'"),
        ({"polcy": "ddqn"}, "polcy: unknown key"),
        ({"step_timeout": 0}, "step_timeout must be positive"),
    ],
)
def test_a_bad_config_is_one_line_naming_the_key_and_what_it_expects(tmp_path, data, message):
    with pytest.raises(ValueError) as err:
        _load(tmp_path, data)
    text = str(err.value)
    assert message in text and "\n" not in text and text.startswith(str(tmp_path / "c.json")), text


def test_a_good_config_round_trips_and_nested_overrides_are_typed(tmp_path):
    cfg = _load(
        tmp_path,
        {
            "vehicles": 4,
            "step_timeout": 3,
            "overrides": {"k_max": 200, "sensor": {"d": 0.9}},
            "net": {"mode": "client", "connect": ["tcp/127.0.0.1:7447"]},
        },
    )
    assert cfg.vehicles == 4 and cfg.step_timeout == 3.0 and isinstance(cfg.net, NetConfig)
    mc = cfg.mission_config()
    assert mc.k_max == 200 and mc.sensor.d == 0.9 and mc.n_vehicles == 4
    again = _load(tmp_path, json.loads(cfg.to_json()))
    assert again == cfg
    assert SwarmConfig(net={"mode": "peer"}).net == NetConfig()  # a caller in Python may pass a dict
    with pytest.raises(ValueError, match="unknown key"):
        SwarmConfig(net={"mdoe": "peer"})
    with pytest.raises(ValueError, match="did you mean 'k_max'"):
        SwarmConfig(overrides={"kmax": 3})


def test_not_an_object_and_not_json_are_clear(tmp_path):
    p = tmp_path / "c.json"
    p.write_text("[1, 2]")
    with pytest.raises(ValueError, match="expected a JSON object"):
        load(p)
    p.write_text("{")
    with pytest.raises(ValueError, match="not valid JSON"):
        load(p)


def test_an_unknown_key_at_any_level_suggests_the_one_meant(tmp_path):
    for data, said in (
        ({"misson": "x"}, "misson: unknown key (did you mean 'mission'?)"),
        ({"net": {"mod": "peer"}}, "net.mod: unknown key (did you mean 'mode'?)"),
        ({"bridge": {"orign_lat": 1.0}}, "bridge.orign_lat: unknown key (did you mean 'origin_lat'?)"),
        ({"zzzz": 1}, "zzzz: unknown key"),
    ):
        with pytest.raises(ValueError) as err:
            _load(tmp_path, data)
        assert said in str(err.value) and "\n" not in str(err.value)
        assert data != {"zzzz": 1} or "did you mean" not in str(err.value)
