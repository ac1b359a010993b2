"""Checkpoints without pickle: safetensors weights plus a readable JSON file of what the model is."""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

from redsdf.errors import CheckpointError
from redsdf.model.baselines import DeepSDFConfig, DeepSDFNet, ECoMaNNConfig, ECoMaNNNet
from redsdf.model.field import LearnedField
from redsdf.model.files import FORMAT, LINKS, METADATA, kept_metadata, read_weights, write
from redsdf.model.redsdf import ReDSDFConfig, ReDSDFNet

# Every architecture a checkpoint may hold, by the name written in model.json.
ARCHITECTURES = {"redsdf": (ReDSDFConfig, ReDSDFNet), "deepsdf": (DeepSDFConfig, DeepSDFNet),
                 "ecomann": (ECoMaNNConfig, ECoMaNNNet)}


def network_for(config, dof: int = 0):
    """An untrained network for an architecture config (ReDSDFConfig, DeepSDFConfig or ECoMaNNConfig)."""
    for config_type, net_type in ARCHITECTURES.values():
        if isinstance(config, config_type):
            return net_type(config, dof=dof)
    raise ValueError(f"no network for a {type(config).__name__}; known: {', '.join(ARCHITECTURES)}")


def _architecture_name(net) -> str:
    return next(name for name, (_, net_type) in ARCHITECTURES.items() if isinstance(net, net_type))


def save(model, directory: str | os.PathLike, extra: dict | None = None) -> Path:
    """Write ``directory``/model.safetensors and model.json (architecture, x_c, body, input layout, ``extra``),
    under temporary names and renamed, metadata last. A per-link model writes its groups and kinematics."""
    if hasattr(model, "groups"):  # the per-link kind (LinkField) writes itself
        return model.save(directory, extra)
    net = model.net
    metadata = {
        "architecture": {"name": _architecture_name(net), **net.config.to_dict(), "dof": net.dof},
        "body": model.metadata.get("body", {"name": model.body_name}),
        "input": {"x": "metres, body base frame, shape (N, 3)", "joint_names": list(model.joint_names),
                  "joint_units": model.metadata.get("joint_units", model.metadata.get("input", {}).get("joint_units", [])),
                  "q_low": net.q_low.tolist(), "q_high": net.q_high.tolist()},
    }
    # What the network itself says (architecture, input, x_c) wins over metadata carried from a loaded file.
    carried = {k: v for k, v in model.metadata.items() if k not in metadata and k not in ("joint_units", "format",
                                                                                       "version")}
    metadata = {**carried, **metadata, "centre": net.centre.tolist(), "length_scale": float(net.length),
                **(extra or {})}
    model.metadata = kept_metadata(write(directory, net.state_dict(), metadata))
    return Path(directory)


PRETRAINED = Path(__file__).resolve().parent.parent / "pretrained"  # models shipped with the package


# Shipped models under their former names: the old name loads the new one, with a DeprecationWarning.
RENAMED = {
    # one per-link human: the same 16 group networks were shipped twice, differing only in the joint limits
    # recorded with them, which a per-link field does not need (it answers within the URDF's limits)
    "human-urdf-links": "human-links",
    "human-motion-links": "human-links",
}


def resolve(directory: str | os.PathLike) -> Path:
    """A checkpoint folder, or the name of a shipped model (``table``, ``human``) when no such folder exists; a
    former name of a shipped model (``RENAMED``) gives its new one, with a DeprecationWarning."""
    path = Path(directory)
    if path.exists():
        return path
    name = str(directory)
    if name in RENAMED and not (PRETRAINED / name / METADATA).exists():
        warnings.warn(f"the shipped model '{name}' is now '{RENAMED[name]}': load it by that name",
                      DeprecationWarning, stacklevel=3)
        name = RENAMED[name]
    if (PRETRAINED / name / METADATA).exists():
        return PRETRAINED / name
    return path


def read_metadata(directory: str | os.PathLike) -> dict:
    """The checkpoint's metadata as a dict (JSON, no code executed)."""
    directory = resolve(directory)
    path = Path(directory) / METADATA
    if not Path(directory).exists():
        raise CheckpointError(f"checkpoint not found: {directory}")
    try:
        metadata = json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"not a redsdf checkpoint (no {METADATA}): {directory}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"checkpoint metadata is corrupted: {path}: {exc}") from None
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        raise CheckpointError(f"not a redsdf checkpoint: {path}")
    return metadata


def load(directory: str | os.PathLike, body: str | None = None):
    """Load a checkpoint folder, or a shipped model by name (``table``, ``human``); with ``body`` given,
    refuse a checkpoint made for another body.

    A ReDSDF comes back as a FastField: ``distance`` runs the fused query without autograd (the same numbers,
    tested against autograd, in about two thirds of the time); its ``net`` is the network, for training.
    A per-link checkpoint (model.json kind "links") comes back as a LinkField.
    """
    directory = resolve(directory)
    metadata = read_metadata(directory)
    body_meta = metadata.get("body", {})
    if body is not None and body_meta.get("name") != body:
        raise CheckpointError(f"checkpoint {directory} models body '{body_meta.get('name')}', not '{body}'")
    if metadata.get("kind") == LINKS:
        from redsdf.model import links

        return links.load(Path(directory), metadata)
    try:
        arch = dict(metadata["architecture"])
        name = arch.pop("name", "redsdf")
        config_type, net_type = ARCHITECTURES[name]
        if name == "redsdf":
            arch.setdefault("blend_units", "metres")  # checkpoints from before the units existed blend in metres
            arch.setdefault("radial_prior", False)  # ... and their f was the network's output alone
        dof = int(arch.pop("dof"))
        joint_names = tuple(metadata["input"]["joint_names"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint metadata is incomplete: {Path(directory) / METADATA}: missing or invalid "
                              f"{exc} (needs architecture with dof, and input.joint_names)") from None
    try:
        net = net_type(config_type(**arch), dof=dof)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint architecture is invalid: {directory}: {exc}") from None
    state = read_weights(directory)
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[1].strip() if len(str(exc).splitlines()) > 1 else str(exc)
        raise CheckpointError(f"checkpoint weights do not match its architecture: {directory}: {first}") from None
    kept = kept_metadata(metadata)
    if isinstance(net, ReDSDFNet):  # queries take the fused path (no autograd); ``.net`` stays the reference
        from redsdf.model.fast import FastField

        return FastField(net, body_name=body_meta.get("name", ""), joint_names=joint_names, metadata=kept)
    return LearnedField(net, body_name=body_meta.get("name", ""), joint_names=joint_names, metadata=kept)
