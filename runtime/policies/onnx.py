"""The exported DDQN policy under onnxruntime: no torch on the boat.

A model carries its observation contract in its metadata (spec version, window radii, sigma,
multi-scale flag, input size, heading order, sensor model, fusion mode). :class:`OnnxPolicy` refuses, with one
clear message, a model whose contract differs from the configuration it is asked to serve.

A model's ``policy_kind`` says what its network chooses: ``headings`` (one of the eight moves a
step; a model without the key is one) or ``options`` (a goal among ``runtime.options``, chosen
when the last one ends: ``runtime.policies.onnx_options``). Both take ``obs`` and
``action_mask`` and return ``q`` and ``action``; :func:`open_model` loads either, and the
``ddqn`` policy runs whichever the file holds.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from runtime.belief import SensorModel
from runtime.grid import HEADING_NAMES
from runtime.observe import LAYOUT_FIELDS, OBS_SPEC_VERSION, ObsSpec
from runtime.policies.base import Situation

# onnxruntime's intra-op threads: 1 on a boat (one decision per step, small matrices; no
# thread pool to wake); ``USV_SWARM_ORT_THREADS=0`` gives onnxruntime's own default (a pool the
# size of the machine), which CI uses once to run the ONNX tests under other kernels
ORT_THREADS_ENV = "USV_SWARM_ORT_THREADS"


def ort_threads() -> int:
    """The intra-op thread count for onnxruntime sessions (0 = onnxruntime's default)."""
    raw = os.environ.get(ORT_THREADS_ENV, "1")
    try:
        n = int(raw)
    except ValueError:
        raise ValueError(f"{ORT_THREADS_ENV} must be a whole number >= 0, got {raw!r}") from None
    if n < 0:
        raise ValueError(f"{ORT_THREADS_ENV} must be a whole number >= 0, got {raw!r}")
    return n


def shipped_models() -> Path:
    """The folder of the shipped models: ``runtime/models`` in an installed wheel (package
    data), else ``models/`` of the source tree (a checkout or an editable install)."""
    here = Path(__file__).resolve().parents[1]
    packaged = here / "models"
    return packaged if packaged.is_dir() else here.parent / "models"


# the model of --policy ddqn when no --model is given; USV_SWARM_MODEL names another
DEFAULT_MODEL = Path(os.environ.get("USV_SWARM_MODEL") or shipped_models() / "ddqn.onnx")


def model_spec(meta: dict[str, str]) -> ObsSpec:
    """The ObsSpec a model's metadata names. Keys this version does not know are dropped; a
    model whose input needed one has another ``obs_size``, which :func:`check_contract` refuses."""
    fields = json.loads(meta.get("obs_spec", "{}") or "{}")
    known = {f.name for f in dataclasses.fields(ObsSpec)}
    return ObsSpec(**{k: v for k, v in fields.items() if k in known})


def check_contract(
    meta: dict[str, str], spec: ObsSpec, sensor: SensorModel | None, fusion: str | None
) -> None:
    """Raise ValueError naming every difference between a model's metadata and the agent's."""
    problems = []
    if meta.get("usv_swarm_obs_spec_version") != str(OBS_SPEC_VERSION):
        problems.append(
            f"observation spec version {meta.get('usv_swarm_obs_spec_version')!r} != {OBS_SPEC_VERSION}"
        )
    try:
        model_spec = json.loads(meta.get("obs_spec", "{}"))
    except json.JSONDecodeError:
        model_spec = {}
    defaults = dataclasses.asdict(ObsSpec())
    for k, v in dataclasses.asdict(spec).items():
        # a field added after a model was exported reads as its default (the old layout)
        theirs = model_spec.get(k, defaults[k])
        if theirs != v:
            problems.append(f"{k} = {theirs!r} in the model, {v!r} here")
    if meta.get("obs_size", str(spec.size)) != str(spec.size):
        problems.append(f"observation size {meta.get('obs_size')} in the model, {spec.size} here")
    if meta.get("heading_order") != ",".join(HEADING_NAMES):
        problems.append(f"heading order {meta.get('heading_order')!r}")
    if sensor is not None:
        model_sensor = json.loads(meta.get("sensor", "{}") or "{}")
        for k, v in dataclasses.asdict(sensor).items():
            if model_sensor.get(k) != v:
                problems.append(f"sensor {k} = {model_sensor.get(k)!r} in the model, {v!r} here")
    if fusion is not None and meta.get("fusion") != fusion:
        problems.append(f"fusion {meta.get('fusion')!r} in the model, {fusion!r} here")
    if problems:
        raise ValueError("model does not match this configuration: " + "; ".join(problems))


KIND_KEY = "policy_kind"
"""The metadata key naming what a model's network chooses (module docstring)."""
KINDS = ("headings", "options")


def model_kind(meta: dict[str, str]) -> str:
    """``headings`` or ``options``: what the model of metadata ``meta`` chooses."""
    kind = meta.get(KIND_KEY, "headings")
    if kind not in KINDS:
        raise ValueError(f"the model's {KIND_KEY} {kind!r} is none of {', '.join(KINDS)}")
    return kind


def open_model(model: str | Path | None) -> tuple[Path, object, dict[str, str]]:
    """(path, onnxruntime session, metadata) of ``model`` (default :data:`DEFAULT_MODEL`); one
    clear error for a missing file, a file onnxruntime cannot load or the wrong inputs."""
    import onnxruntime as ort

    path = Path(model) if model is not None else DEFAULT_MODEL
    if not path.is_file():
        named = (
            " (named by $USV_SWARM_MODEL)"
            if path == DEFAULT_MODEL and os.environ.get("USV_SWARM_MODEL")
            else ""
        )
        raise FileNotFoundError(f"model file not found: {path}{named}")
    try:
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = ort_threads()
        session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types for bad files
        raise ValueError(f"{path}: not a loadable ONNX model ({exc.__class__.__name__})") from None
    meta = dict(session.get_modelmeta().custom_metadata_map)
    names = {i.name for i in session.get_inputs()}
    if names != {"obs", "action_mask"}:
        raise ValueError(f"{path}: expected inputs obs and action_mask, found {sorted(names)}")
    try:
        model_kind(meta)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return path, session, meta


def served_spec(path: Path, meta: dict[str, str], spec: ObsSpec | None) -> ObsSpec:
    """``spec``, else the one the model's metadata names (a clear error if it is malformed)."""
    try:
        return spec or model_spec(meta)
    except (TypeError, ValueError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: bad observation spec in the model's metadata ({exc})") from None


Opened = tuple[Path, object, dict[str, str]]
"""What :func:`open_model` returns: the path, the onnxruntime session and the metadata."""


def load_model(
    model: str | Path | None,
    kind: str,
    spec: ObsSpec | None,
    sensor: SensorModel | None,
    fusion: str | None,
    opened: Opened | None = None,
) -> tuple[Path, object, dict[str, str], ObsSpec]:
    """(path, session, metadata, spec) of a model of ``kind``, checked against the configuration
    it is to serve (``spec``, else its own; ``sensor`` and ``fusion`` where given); ``opened``:
    :func:`open_model`'s result where the caller has it already."""
    path, session, meta = opened or open_model(model)
    if model_kind(meta) != kind:
        raise ValueError(f"{path}: the model chooses {model_kind(meta)}, not {kind}")
    spec = served_spec(path, meta, spec)
    check_contract(meta, spec, sensor, fusion)
    return path, session, meta, spec


class OnnxPolicy:
    """Greedy masked DDQN policy over headings from an exported ONNX file."""

    name = "ddqn"

    def __init__(
        self,
        model: str | Path | None = None,
        spec: ObsSpec | None = None,
        sensor: SensorModel | None = None,
        fusion: str | None = None,
        opened: Opened | None = None,
    ) -> None:
        self.path, self.session, self.meta, self.spec = load_model(
            model, "headings", spec, sensor, fusion, opened
        )
        self._checked: tuple | None = None

    def act(self, s: Situation) -> np.ndarray:
        key = (s.spec, s.sensor)
        if self._checked != key:  # the situation's configuration must match the model too
            check_contract(self.meta, s.spec, s.sensor, None)
            self._checked = key
        obs = s.policy_input()
        mask = np.ascontiguousarray(s.mask, dtype=bool)
        (action,) = self.session.run(["action"], {"obs": obs, "action_mask": mask})
        return action.astype(np.int64)


def model_layout(spec: ObsSpec, model: str | Path | None) -> tuple[ObsSpec, dict[str, str]]:
    """``spec`` with the model's observation-layout fields (``LAYOUT_FIELDS``), and the
    model's metadata: how a mission adopts the layout a model was trained with. A bad file
    raises open_model's clear error; the radii are still checked when the policy is made."""
    path, _, meta = open_model(model)
    theirs = served_spec(path, meta, None)
    check_contract(meta, theirs, None, None)
    layout = dataclasses.replace(spec, **{k: getattr(theirs, k) for k in LAYOUT_FIELDS})
    return layout, meta
