"""ONNX export of a trained Q-network, with the observation contract in the model's metadata.

The exported graph takes ``obs`` (batch, obs_size) float32 and ``action_mask`` (batch, 8) bool
and returns ``q`` (batch, 8) and ``action`` (batch,) int64 -- the best *allowed* heading, so a
boat cannot pick a masked move even if its caller forgets the mask. The batch is dynamic.
Export fails loudly (and leaves no file) unless onnxruntime reproduces torch's Q values on
random inputs within ``rtol`` of the largest |Q| plus an absolute floor ``atol``
(:func:`parity_tolerance`): the kernels of torch and onnxruntime sum in different orders, and
how they round differs between CPUs (Intel and AMD, AVX2 and AVX-512), so an absolute bound on
Q values of any magnitude would hold on one machine only. float32 carries about 7 digits;
1e-4 of the scale leaves room for the rounding of a few hundred terms per layer and still
catches a wrong graph (a dropped bias or layer moves Q by far more). The chosen actions must
agree wherever torch's best two allowed Q values are further apart than the tolerance.

A checkpoint of the Double DQN over options (``trainer.options_ddqn``) exports the same way,
with ``policy_kind`` ``options``: ``obs`` is then the option input
(``runtime.option_input``), ``action_mask`` the offered options, and the graph lowers every
goal option's value by the run's ``deviation_margin`` before it chooses (``q`` is the
network's own); the metadata adds the option contract
(``runtime.policies.onnx_options``).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from runtime.grid import HEADING_NAMES
from runtime.observe import OBS_SPEC_VERSION
from trainer.checkpoint import load_checkpoint, read_checkpoint
from trainer.network import QNetwork


class _Exported(nn.Module):
    def __init__(self, net: QNetwork, penalty: torch.Tensor) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("penalty", penalty)

    def forward(self, obs: torch.Tensor, action_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        q = self.net(obs)
        masked = torch.where(action_mask, q - self.penalty, torch.full_like(q, -1e30))
        return q, torch.argmax(masked, dim=1)


def metadata(tc_dict: dict, spec: object, sensor: object, fusion: str) -> dict[str, str]:
    """The contract a runtime checks before it trusts the model."""
    return {
        "usv_swarm_obs_spec_version": str(OBS_SPEC_VERSION),
        "obs_spec": json.dumps(dataclasses.asdict(spec), sort_keys=True),
        "obs_size": str(spec.size),
        "heading_order": ",".join(HEADING_NAMES),
        "sensor": json.dumps(dataclasses.asdict(sensor), sort_keys=True),
        "fusion": fusion,
        "scenarios": ",".join(tc_dict["scenarios"]),
        "train_config": json.dumps(tc_dict, sort_keys=True, default=str),
    }


def parity_tolerance(q: np.ndarray, rtol: float = 1e-4, atol: float = 1e-5) -> float:
    """The largest |dQ| between two runtimes that counts as rounding: ``rtol`` of the largest
    |Q| compared plus the floor ``atol`` (for Q values near zero)."""
    return float(rtol * np.abs(q).max() + atol)


def _same_actions(q: np.ndarray, mask: np.ndarray, a_o: np.ndarray, a_t: np.ndarray, tol: float) -> bool:
    """The two runtimes chose the same heading on every row whose best allowed Q leads the
    next by more than ``tol`` (a closer tie may break either way under rounding)."""
    top2 = np.sort(np.where(mask, q, -np.inf), axis=1)[:, -2:]
    decided = (top2[:, 1] - top2[:, 0]) > 2 * tol
    return bool(np.array_equal(a_o[decided], a_t[decided]))


def export(
    ckpt: Path,
    out: Path,
    vehicle: int = 0,
    rtol: float = 1e-4,
    atol: float = 1e-5,
    samples: int = 512,
) -> dict[str, str]:
    """Export ``ckpt`` (the network of ``vehicle`` when each vehicle has its own; a run over
    options has one) to ``out``; return the metadata written, with the parity figures."""
    from trainer.options_ddqn import is_option_checkpoint, load_options

    ck = read_checkpoint(ckpt)  # once: either trainer's loader takes it as read
    if is_option_checkpoint(ck):
        from runtime.option_input import option_contract
        from runtime.options import OPTIONS, RULE_OPTION

        if vehicle != 0:
            raise ValueError(f"vehicle {vehicle} out of range: a run over options has one network")
        otc, net = load_options(ckpt, ck)
        cfg = otc.mission(otc.scenarios[0])
        penalty = torch.full((OPTIONS,), float(otc.deviation_margin))
        penalty[RULE_OPTION] = 0.0
        meta = metadata(dataclasses.asdict(otc), cfg.obs, cfg.sensor, cfg.fusion)
        contract = option_contract(cfg.obs.size)
        meta.update(policy_kind="options", option_contract=json.dumps(contract, sort_keys=True))
        return write_onnx(
            _Exported(net, penalty), contract["input_size"], OPTIONS, out, meta, rtol, atol, samples
        )
    tc, q, _ = load_checkpoint(ckpt, ck)
    if not 0 <= vehicle < len(q.nets):
        raise ValueError(f"vehicle {vehicle} out of range: the checkpoint has {len(q.nets)} network(s)")
    cfg = tc.mission(tc.scenarios[0])
    meta = metadata(dataclasses.asdict(tc), cfg.obs, cfg.sensor, tc.fusion)
    meta["policy_kind"] = "headings"
    model = _Exported(q.nets[vehicle], torch.zeros(8))
    return write_onnx(model, cfg.obs.size, 8, out, meta, rtol, atol, samples)


def write_onnx(
    model: _Exported,
    dim: int,
    k: int,
    out: Path,
    meta: dict[str, str],
    rtol: float,
    atol: float,
    samples: int,
) -> dict[str, str]:
    """Write ``model`` (inputs of ``dim``, ``k`` choices) with ``meta`` to ``out`` and check
    onnxruntime against torch on ``samples`` random inputs (module docstring)."""
    import onnx
    import onnxruntime as ort

    model = model.eval()
    ex_obs, ex_mask = torch.zeros(2, dim), torch.ones(2, k, dtype=torch.bool)
    out.parent.mkdir(parents=True, exist_ok=True)
    batch = torch.export.Dim("batch")
    program = torch.onnx.export(
        model,
        (ex_obs, ex_mask),
        input_names=["obs", "action_mask"],
        output_names=["q", "action"],
        dynamic_shapes=({0: batch}, {0: batch}),
        dynamo=True,
        verbose=False,
    )
    program.save(str(out), external_data=False)
    proto = onnx.load(str(out))
    for key, v in meta.items():
        proto.metadata_props.append(onnx.StringStringEntryProto(key=key, value=v))
    onnx.save(proto, str(out))

    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, size=(samples, dim)).astype(np.float32)
    mask = rng.random((samples, k)) < 0.5
    mask[np.arange(samples), rng.integers(0, k, samples)] = True
    with torch.no_grad():
        q_t, a_t = model(torch.from_numpy(obs), torch.from_numpy(mask))
        ranked = (q_t - model.penalty).numpy()
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    q_o, a_o = sess.run(["q", "action"], {"obs": obs, "action_mask": mask})
    q_t, a_t = q_t.numpy(), a_t.numpy()
    err = float(np.abs(q_o - q_t).max())
    tol = parity_tolerance(q_t, rtol, atol)
    if err > tol or not _same_actions(ranked, mask, a_o, a_t, tol):
        out.unlink(missing_ok=True)
        raise ValueError(
            f"ONNX parity check failed: max |dQ| = {err:.3g} > {tol:.3g} (or actions differ); no model written"
        )
    meta["parity_max_abs_dq"] = f"{err:.3g}"
    meta["parity_tolerance"] = f"{tol:.3g}"
    return meta
