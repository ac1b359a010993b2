"""Checkpoints without pickle: safetensors weights plus a readable JSON file of what the model is."""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from redsdf.atomic import atomic_path, write_text
from redsdf.errors import CheckpointError
from redsdf.model.field import LearnedField
from redsdf.model.redsdf import ReDSDFConfig, ReDSDFNet

from redsdf.model.baselines import DeepSDFConfig, DeepSDFNet, ECoMaNNConfig, ECoMaNNNet

# Every architecture a checkpoint may hold, by the name written in model.json.
ARCHITECTURES = {"redsdf": (ReDSDFConfig, ReDSDFNet), "deepsdf": (DeepSDFConfig, DeepSDFNet),
                 "ecomann": (ECoMaNNConfig, ECoMaNNNet)}
WEIGHTS = "model.safetensors"
METADATA = "model.json"
FORMAT = "redsdf-checkpoint"
FORMAT_VERSION = 1


def network_for(config, dof: int = 0):
    """An untrained network for an architecture config (ReDSDFConfig, DeepSDFConfig or ECoMaNNConfig)."""
    for config_type, net_type in ARCHITECTURES.values():
        if isinstance(config, config_type):
            return net_type(config, dof=dof)
    raise ValueError(f"no network for a {type(config).__name__}; known: {', '.join(ARCHITECTURES)}")


def _architecture_name(net) -> str:
    return next(name for name, (_, net_type) in ARCHITECTURES.items() if isinstance(net, net_type))


def save(model: LearnedField, directory: str | os.PathLike, extra: dict | None = None) -> Path:
    """Write ``directory``/model.safetensors and model.json (architecture, x_c, body, input layout, ``extra``).

    Both files are written under temporary names and renamed, metadata last, so that a reader never
    sees new weights with old metadata marked complete.
    """
    from safetensors.torch import save_file

    from redsdf.model.links import LinkField

    if isinstance(model, LinkField):  # the per-link kind writes its groups and kinematics
        return model.save(directory, extra)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    net = model.net
    metadata = {
        "format": FORMAT, "version": FORMAT_VERSION,
        "architecture": {"name": _architecture_name(net), **net.config.to_dict(), "dof": net.dof},
        "body": model.metadata.get("body", {"name": model.body_name}),
        "input": {"x": "metres, body base frame, shape (N, 3)", "joint_names": list(model.joint_names),
                  "joint_units": model.metadata.get("joint_units", model.metadata.get("input", {}).get("joint_units", [])),
                  "q_low": net.q_low.tolist(), "q_high": net.q_high.tolist()},
    }
    # What the network itself says (architecture, input, x_c) wins over metadata carried from a loaded file.
    carried = {k: v for k, v in model.metadata.items() if k not in metadata and k not in ("joint_units",)}
    metadata = {**carried, **metadata, "centre": net.centre.tolist(), "length_scale": float(net.length),
                **(extra or {})}
    state = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    with atomic_path(directory / WEIGHTS) as tmp:
        save_file(state, str(tmp), metadata={"format": FORMAT})
    write_text(directory / METADATA, json.dumps(metadata, indent=1))
    model.metadata = {k: v for k, v in metadata.items() if k not in ("format", "version")}
    return directory


PRETRAINED = Path(__file__).resolve().parent.parent / "pretrained"  # models shipped with the package


def resolve(directory: str | os.PathLike) -> Path:
    """A checkpoint folder, or the name of a shipped model (``table``, ``human``) when no such folder exists."""
    path = Path(directory)
    if not path.exists() and (PRETRAINED / str(directory) / METADATA).exists():
        return PRETRAINED / str(directory)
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
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    directory = resolve(directory)
    metadata = read_metadata(directory)
    body_meta = metadata.get("body", {})
    if body is not None and body_meta.get("name") != body:
        raise CheckpointError(f"checkpoint {directory} models body '{body_meta.get('name')}', not '{body}'")
    if metadata.get("kind") == "links":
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
    try:
        state = load_file(str(Path(directory) / WEIGHTS))
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint weights are missing: {Path(directory) / WEIGHTS}") from None
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"checkpoint weights are truncated or corrupted: {Path(directory) / WEIGHTS}: {exc}") from None
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[1].strip() if len(str(exc).splitlines()) > 1 else str(exc)
        raise CheckpointError(f"checkpoint weights do not match its architecture: {directory}: {first}") from None
    if not all(torch.isfinite(v).all() for v in state.values()):
        raise CheckpointError(f"checkpoint weights contain NaN or infinite values: {directory}")
    kept = {k: v for k, v in metadata.items() if k not in ("format", "version")}
    if isinstance(net, ReDSDFNet):  # queries take the fused path (no autograd); ``.net`` stays the reference
        from redsdf.model.fast import FastField

        return FastField(net, body_name=body_meta.get("name", ""), joint_names=joint_names, metadata=kept)
    return LearnedField(net, body_name=body_meta.get("name", ""), joint_names=joint_names, metadata=kept)
