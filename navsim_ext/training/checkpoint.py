"""Load an agent's weights from a Lightning checkpoint of ``AgentLightningModule`` or a plain state dict.

NAVSIM agents do ``torch.load(path)["state_dict"]`` and strip ``"agent."``; this is the same, with a clear
error for a missing/unreadable file and a prefix strip that only touches the leading ``agent.``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, Optional, Union

import torch

LIGHTNING_PREFIX = "agent."


def load_agent_state_dict(
    checkpoint_path: Union[str, Path],
    map_location: Optional[Union[str, torch.device]] = "cpu",
    key: str = "state_dict",
) -> Dict[str, torch.Tensor]:
    """State dict of the agent stored in ``checkpoint_path``, keys without the Lightning ``agent.`` prefix.

    ``key``: which entry of a Lightning checkpoint; ``"current_model_state"`` is the raw weights of a run trained
    with an EMA (whose ``state_dict`` holds the average). KeyError naming the file and its keys when absent."""
    path = Path(checkpoint_path)
    if not path.is_file():
        raise FileNotFoundError(f"agent checkpoint {path} does not exist")
    try:
        # weights_only=False: Lightning checkpoints hold loop/callback state; torch>=2.6 defaults to True.
        payload: Any = torch.load(str(path), map_location=map_location, weights_only=False)
    except Exception as error:  # torch raises many types for a damaged zip/pickle
        raise RuntimeError(f"cannot read agent checkpoint {path}: {type(error).__name__}: {error}") from error
    if key != "state_dict":
        if not isinstance(payload, dict) or key not in payload:
            found = sorted(payload) if isinstance(payload, dict) else type(payload).__name__
            raise KeyError(f"agent checkpoint {path} has no {key!r} entry (found: {found})")
        payload = payload[key]
    state_dict = payload.get("state_dict", payload) if isinstance(payload, dict) else None
    if not isinstance(state_dict, dict) or not all(isinstance(v, torch.Tensor) for v in state_dict.values()):
        raise ValueError(f"agent checkpoint {path} holds neither a Lightning checkpoint nor a state dict of tensors")
    if any(key.startswith(LIGHTNING_PREFIX) for key in state_dict):
        state_dict = {
            (key[len(LIGHTNING_PREFIX):] if key.startswith(LIGHTNING_PREFIX) else key): value
            for key, value in state_dict.items()
        }
    return state_dict


def load_agent_weights(agent: torch.nn.Module, checkpoint_path: Union[str, Path]) -> None:
    """``agent.load_state_dict`` from ``checkpoint_path`` (strict), naming the file on a key/shape mismatch."""
    state_dict = load_agent_state_dict(checkpoint_path)
    try:
        agent.load_state_dict(state_dict, strict=True)
    except RuntimeError as error:
        raise RuntimeError(f"checkpoint {checkpoint_path} does not fit {type(agent).__name__}: {error}") from error
