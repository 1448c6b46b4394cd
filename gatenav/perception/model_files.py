"""Reading and writing the detectors' weight files: torch state dicts and ONNX metadata.

Onboard and offline code share these: the runtime detector loads what training saved and what
export / quantization wrote. ONNX metadata (``metadata_props``) carries ``gatenav.model`` (name),
``gatenav.kind`` (regression / heatmap), ``gatenav.model_id`` and ``gatenav.precision``.
"""

from __future__ import annotations

from pathlib import Path

INPUT_NAME, OUTPUT_NAME = "image", "output"
WEIGHTS_DIR = Path(__file__).parent / "weights"  # the shipped weights and their model cards


def load_weights(model, path: str | Path) -> dict:
    """Load a ``.pt`` file (a state dict, or a checkpoint with ``model``) into ``model``; returns the checkpoint."""
    import torch

    ck = torch.load(path, map_location="cpu", weights_only=False)
    state = ck["model"] if isinstance(ck, dict) and "model" in ck else ck
    model.load_state_dict(state)
    return ck if isinstance(ck, dict) else {}


def save_weights(model, path: str | Path, meta: dict | None = None) -> None:
    import torch

    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    torch.save({"model": state, "meta": meta or {}}, path)


def set_metadata(onnx_model, **props) -> None:
    existing = {p.key: p for p in onnx_model.metadata_props}
    for k, v in props.items():
        key = f"gatenav.{k}"
        if key in existing:
            existing[key].value = str(v)
        else:
            p = onnx_model.metadata_props.add()
            p.key, p.value = key, str(v)


def read_metadata(onnx_model) -> dict:
    return {p.key.removeprefix("gatenav."): p.value for p in onnx_model.metadata_props if p.key.startswith("gatenav.")}
