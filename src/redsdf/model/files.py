"""The checkpoint folder on disk, for every kind of model: safetensors weights and a JSON model.json, no pickle."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from redsdf.atomic import atomic_path, write_text
from redsdf.errors import CheckpointError

WEIGHTS = "model.safetensors"
METADATA = "model.json"
FORMAT = "redsdf-checkpoint"
FORMAT_VERSION = 1
LINKS = "links"  # model.json "kind" of a per-link checkpoint (redsdf.model.links); absent for one network


def write(directory: str | Path, state: dict[str, torch.Tensor], metadata: dict) -> Path:
    """Write ``state`` as ``directory``/model.safetensors and ``metadata`` (with the format stamped) as
    model.json, each under a temporary name and renamed, metadata last: a reader never sees new weights with
    old metadata marked complete. Returns the metadata as written."""
    from safetensors.torch import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    metadata = {"format": FORMAT, "version": FORMAT_VERSION, **metadata}
    tensors = {k: v.detach().cpu().contiguous() for k, v in state.items()}
    with atomic_path(directory / WEIGHTS) as tmp:
        save_file(tensors, str(tmp), metadata={"format": FORMAT})
    write_text(directory / METADATA, json.dumps(metadata, indent=1))
    return metadata


def read_weights(directory: str | Path) -> dict[str, torch.Tensor]:
    """Every tensor of ``directory``/model.safetensors; CheckpointError when missing, corrupted or not finite."""
    from safetensors.torch import load_file

    path = Path(directory) / WEIGHTS
    try:
        state = load_file(str(path))
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint weights are missing: {path}") from None
    except Exception as exc:  # safetensors raises its own error type (and OSError) for truncated files
        raise CheckpointError(f"checkpoint weights are truncated or corrupted: {path}: {exc}") from None
    if not all(torch.isfinite(v).all() for v in state.values()):
        raise CheckpointError(f"checkpoint weights contain NaN or infinite values: {directory}")
    return state


def kept_metadata(metadata: dict) -> dict:
    """What a loaded model carries of its model.json (the file format's own stamps left out)."""
    return {k: v for k, v in metadata.items() if k not in ("format", "version")}
