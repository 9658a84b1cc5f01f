"""Atomic checkpoint files that load with ``torch.load(weights_only=True)``.

A checkpoint is a dict of plain Python types and tensors only:

``{"format": "so3pose-checkpoint", "version": 1, "model_name": str, "model_config": dict,
"obj_ids": [int], "keypoints": {str(obj_id): (K+1, 3) tensor, centre last}, "model_points":
{str(obj_id): (P, 3) tensor, metres, object frame}, "diameters": {str(obj_id): float},
"model": state_dict, "optimizer": state_dict | None, "scheduler": dict | None,
"scaler": dict | None, "step": int, "epoch": int, "epoch_step": int, "elapsed_s": float,
"best_metric": float | None, "rng": dict, "world_size": int, "train_config": dict,
"symmetric_ids": [int]}``

Files are written to ``path.tmp`` in the same folder, flushed and fsync'ed, then moved into place
with ``os.replace`` (atomic on POSIX), so a killed process never leaves a half-written checkpoint
under the final name.
"""

import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from so3pose.errors import So3poseError

FORMAT = "so3pose-checkpoint"
VERSION = 1


def atomic_torch_save(obj: Any, path: str | Path) -> None:
    """``torch.save`` to ``path`` atomically (tmp file in the same folder + ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def rng_state() -> dict[str, Any]:
    """Python, numpy and torch RNG states as weights_only-loadable values."""
    np_state: Any = np.random.get_state()  # noqa: NPY002 (global state saved for resume)
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": {
            "keys": torch.from_numpy(np.asarray(np_state[1], dtype=np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` returned."""
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    keys = n["keys"].numpy().astype(np.uint32)
    np.random.set_state(  # noqa: NPY002
        ("MT19937", keys, n["pos"], n["has_gauss"], n["cached_gaussian"])
    )
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: str | Path, **fields: Any) -> None:
    """Write a checkpoint dict (see module docstring) atomically; adds format and version."""
    ckpt = {"format": FORMAT, "version": VERSION, **fields}
    atomic_torch_save(ckpt, path)


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint file from a run folder (``best.pt``, else ``last.pt``) or a file path."""
    path = Path(path)
    if path.is_dir():
        for name in ("best.pt", "last.pt"):
            if (path / "checkpoints" / name).is_file():
                return path / "checkpoints" / name
        raise So3poseError(f"{path}: run folder without checkpoints/best.pt or checkpoints/last.pt")
    if not path.is_file():
        raise So3poseError(f"run folder or checkpoint not found: {path}")
    return path


def read_torch_file(
    path: Path, what: str = "checkpoint", map_location: str | torch.device = "cpu"
) -> Any:
    """``torch.load(path, weights_only=True)``; So3poseError naming ``what`` and the file when it
    is missing or unreadable (corrupt zip, truncated file, unpickling refused, ...)."""
    if not path.is_file():
        raise So3poseError(f"{what} not found: {path}")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is one error
        reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise So3poseError(
            f"cannot read {what} {path}: corrupt or not a {what} ({reason[:120]})"
        ) from None


def load_checkpoint(
    path: str | Path,
    expected_model_config: dict[str, Any] | None = None,
    map_location: str | torch.device = "cpu",
) -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True`` and check it is one of ours.

    Args:
        path: checkpoint file.
        expected_model_config: when given, the checkpoint's ``model_config`` must equal it.
        map_location: where tensors are loaded.

    Raises:
        So3poseError: missing, corrupt or foreign file, or a checkpoint of another config.
    """
    path = Path(path)
    ckpt = read_torch_file(path, "checkpoint", map_location)
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise So3poseError(f"{path} is not a so3pose checkpoint")
    if ckpt.get("version") != VERSION:
        raise So3poseError(f"{path}: unsupported checkpoint version {ckpt.get('version')}")
    if expected_model_config is not None:
        diff = config_difference(ckpt.get("model_config", {}), expected_model_config)
        if diff:
            raise So3poseError(
                f"checkpoint {path} belongs to another model config (differs in: {', '.join(diff)})"
            )
    return ckpt


def config_difference(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """Names of the keys whose values differ between two (JSON-like) config dicts."""
    return sorted(k for k in set(a) | set(b) if _norm(a.get(k)) != _norm(b.get(k)))


def _norm(x: Any) -> Any:
    if isinstance(x, (list, tuple)):
        return [_norm(v) for v in x]
    if isinstance(x, dict):
        return {str(k): _norm(v) for k, v in x.items()}
    return x


def load_model_state(model: torch.nn.Module, ckpt: dict[str, Any], source: str) -> None:
    """``model.load_state_dict(strict=True)`` with a one-line error on mismatch.

    Raises:
        So3poseError: naming the first missing / unexpected / differently shaped tensor.
    """
    state = ckpt.get("model")
    if not isinstance(state, dict):
        raise So3poseError(f"checkpoint {source} holds no model weights")
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shapes = [k for k in own if k in state and tuple(own[k].shape) != tuple(state[k].shape)]
    problems = []
    if missing:
        problems.append(f"{len(missing)} missing tensor(s) (e.g. {missing[0]})")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected tensor(s) (e.g. {unexpected[0]})")
    if shapes:
        k = shapes[0]
        problems.append(f"{len(shapes)} shape mismatch(es) (e.g. {k}: "
                        f"{tuple(state[k].shape)} vs {tuple(own[k].shape)})")  # fmt: skip
    if problems:
        raise So3poseError(f"checkpoint {source} does not fit the model: {'; '.join(problems)}")
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise So3poseError(f"checkpoint {source} does not fit the model: {first[:160]}") from None
