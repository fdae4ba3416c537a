import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from runtime.mission import scenario
from runtime.options import RULE_OPTION
from runtime.policies import make_policy
from runtime.policies.onnx import OnnxPolicy
from runtime.policies.onnx_options import OnnxOptionPolicy
from sim_bridge.batch import BatchCore
from sim_bridge.rollout import run_batch
from tests.trainer.option_models import gain_checkpoint
from trainer.evaluate import for_policy
from trainer.export import export, parity_tolerance
from trainer.options_ddqn import prefer_rule

ROOT = Path(__file__).parents[2]


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("options")
    tc, q = gain_checkpoint(d / "o.pt")
    meta = export(d / "o.pt", d / "o.onnx")
    return tc, q, d / "o.onnx", meta


class _Both(OnnxOptionPolicy):
    """The exported policy, recording beside each choice the torch network's on the same input."""

    def __init__(self, q, margin, *a, **kw):
        super().__init__(*a, **kw)
        self.q, self.margin, self.rows = q, margin, []

    def choose(self, s, rows, goals, available):
        import runtime.option_input as oi

        pick = super().choose(s, rows, goals, available)
        x = oi.option_input(s, rows, s.policy_input()[rows], goals, available)
        with torch.no_grad():
            ranked = prefer_rule(self.q(torch.from_numpy(x)), self.margin).numpy()
        self.rows.append((ranked, available.copy(), pick))
        return pick


def test_an_option_model_exports_with_its_contracts_and_chooses_as_torch(exported):
    tc, q, path, meta = exported
    assert meta["policy_kind"] == "options" and float(meta["parity_max_abs_dq"]) <= float(
        meta["parity_tolerance"]
    )
    contract = json.loads(meta["option_contract"])
    assert contract["options"] == RULE_OPTION + 1 and contract["input_size"] == q.net[0].in_features
    # the ddqn policy runs whichever network the file holds; evaluation adopts its layout
    base = scenario("small", fusion="evidence", protocol="field")
    cfg, kwargs = for_policy(base, "ddqn", str(path), True)
    assert cfg.obs.multiscale and not base.obs.multiscale
    assert isinstance(make_policy("ddqn", **kwargs), OnnxOptionPolicy)
    pol = _Both(q, tc.deviation_margin, **kwargs)
    res = run_batch(BatchCore(cfg, 3), pol, [0, 1, 2])
    assert res["complete"].all() and not res["collided"].any()
    ranked = np.concatenate([r for r, _, _ in pol.rows])
    available = np.concatenate([a for _, a, _ in pol.rows])
    pick = np.concatenate([p for _, _, p in pol.rows])
    assert available[np.arange(pick.size), pick].all()  # only offered options
    assert 0.2 < (pick != RULE_OPTION).mean() < 0.95  # both kinds of option are flown
    # where torch's best two offered values are further apart than rounding, the same choice
    top2 = np.sort(np.where(available, ranked, -np.inf), axis=1)[:, -2:]
    decided = top2[:, 1] - top2[:, 0] > 2 * parity_tolerance(ranked)
    assert decided.mean() > 0.5  # options of no gain tie exactly
    assert np.array_equal(pick[decided], np.argmax(np.where(available, ranked, -np.inf), axis=1)[decided])


def test_a_model_of_the_other_kind_or_other_options_is_refused(exported, tmp_path):
    _, _, path, _ = exported
    with pytest.raises(ValueError, match="chooses options, not headings"):
        OnnxPolicy(path)
    with pytest.raises(ValueError, match="chooses headings, not options"):
        OnnxOptionPolicy(ROOT / "models" / "ddqn.onnx")
    proto = onnx.load(str(path))
    for p in proto.metadata_props:
        if p.key == "option_contract":
            theirs = json.loads(p.value)
            p.value = json.dumps({**theirs, "option_ranges": [1, 2, 3]})
    onnx.save(proto, str(tmp_path / "other.onnx"))
    with pytest.raises(ValueError, match=r"option_ranges = \[1, 2, 3\] in the model, \[1, 2, 4\] here"):
        make_policy("ddqn", model=tmp_path / "other.onnx")
    for p in proto.metadata_props:
        if p.key == "policy_kind":
            p.value = "waypoints"
    onnx.save(proto, str(tmp_path / "odd.onnx"))
    with pytest.raises(ValueError, match="policy_kind 'waypoints' is none of headings, options"):
        make_policy("ddqn", model=tmp_path / "odd.onnx")


def test_the_export_command_writes_an_option_model_and_refuses_a_second_vehicle(tmp_path):
    gain_checkpoint(tmp_path / "o.pt")
    cli = [sys.executable, "-m", "usv_swarm", "export", str(tmp_path / "o.pt")]
    r = subprocess.run(
        [*cli, str(tmp_path / "m.onnx")], capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "m.json").read_text())["policy_kind"] == "options"
    r = subprocess.run(
        [*cli, str(tmp_path / "n.onnx"), "--vehicle", "1"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert r.returncode != 0 and "a run over options has one network" in r.stderr
    assert not (tmp_path / "n.onnx").exists()
