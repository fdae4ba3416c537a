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
from trainer.checkpoint import load_checkpoint
from trainer.network import QNetwork


class _Exported(nn.Module):
    def __init__(self, net: QNetwork) -> None:
        super().__init__()
        self.net = net

    def forward(self, obs: torch.Tensor, action_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        q = self.net(obs)
        masked = torch.where(action_mask, q, torch.full_like(q, -1e30))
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
    """Export ``ckpt`` (the network of ``vehicle`` when each vehicle has its own) to ``out``."""
    import onnx
    import onnxruntime as ort

    tc, q, _ = load_checkpoint(ckpt)
    if not 0 <= vehicle < len(q.nets):
        raise ValueError(f"vehicle {vehicle} out of range: the checkpoint has {len(q.nets)} network(s)")
    net = q.nets[vehicle]
    cfg = tc.mission(tc.scenarios[0])
    model = _Exported(net).eval()
    dim = cfg.obs.size
    ex_obs, ex_mask = torch.zeros(2, dim), torch.ones(2, 8, dtype=torch.bool)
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
    meta = metadata(dataclasses.asdict(tc), cfg.obs, cfg.sensor, tc.fusion)
    for k, v in meta.items():
        proto.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
    onnx.save(proto, str(out))

    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, size=(samples, dim)).astype(np.float32)
    mask = rng.random((samples, 8)) < 0.5
    mask[np.arange(samples), rng.integers(0, 8, samples)] = True
    with torch.no_grad():
        q_t, a_t = model(torch.from_numpy(obs), torch.from_numpy(mask))
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    q_o, a_o = sess.run(["q", "action"], {"obs": obs, "action_mask": mask})
    q_t, a_t = q_t.numpy(), a_t.numpy()
    err = float(np.abs(q_o - q_t).max())
    tol = parity_tolerance(q_t, rtol, atol)
    if err > tol or not _same_actions(q_t, mask, a_o, a_t, tol):
        out.unlink(missing_ok=True)
        raise ValueError(
            f"ONNX parity check failed: max |dQ| = {err:.3g} > {tol:.3g} (or actions differ); no model written"
        )
    meta["parity_max_abs_dq"] = f"{err:.3g}"
    meta["parity_tolerance"] = f"{tol:.3g}"
    return meta
