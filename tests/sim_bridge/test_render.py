import numpy as np

from runtime.belief import SensorModel
from sim_bridge.render import figure, log_figure


def _labels(fig):
    return fig.axes[0].get_legend_handles_labels()[1]


def test_the_picture_keys_every_vehicle_and_its_start_and_lists_only_what_it_shows():
    traj = np.array([[[1, 1], [5, 5]], [[2, 1], [5, 6]], [[3, 1], [5, 7]]])
    none = np.zeros((8, 8), dtype=bool)
    labels = _labels(figure(8, 8, none, np.array([[4, 4]]), traj, None, SensorModel(), "t"))
    assert labels == ["target", "usv-0", "usv-1", "start", "end"]  # no obstacle, no declared cell
    rock = none.copy()
    rock[2, 2] = True
    belief = np.zeros((1, 8, 8), dtype=np.float32)
    belief[0, 4, 4] = -9.0  # a declared cell
    fig = figure(8, 8, rock, np.array([[4, 4]]), traj, belief, SensorModel(), "t")
    assert {"obstacle", "declared"} <= set(_labels(fig))
    assert len(fig.axes) == 2  # the map's colour bar


def test_the_swarm_log_picture_shows_the_station_map():
    belief = np.zeros((6, 6))
    belief[2, 3] = -9.0
    log = {
        "width": 6,
        "height": 6,
        "obstacles": [],
        "targets": [[3, 2]],
        "trajectories": [[[0, 0]], [[1, 0]]],
        "station_belief": belief.tolist(),
        "outcome": {"scenario": "s", "policy": "p", "found": True, "steps": 1},
    }
    fig = log_figure(log)
    assert "declared" in _labels(fig) and "obstacle" not in _labels(fig)
    assert "ground station" in fig.axes[1].get_ylabel()
    image = fig.axes[0].get_images()[0].get_array()
    # a cell never looked at is masked (drawn grey), not a probability of 0.5
    assert image[2, 3] > 0.99 and np.ma.is_masked(image[0, 0])
