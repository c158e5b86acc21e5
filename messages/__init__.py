"""bgloco.messages: LCM bindings, channel names, validation and the LCM connection.

The Python bindings in `bgloco.messages.bglcm` are generated from `lcm_types/`
by `make messages` (lcm-gen from the lcm wheel); they are not committed, so the
`.lcm` files stay the one source of truth (docs/messages.md).
"""

try:
    from . import bglcm  # noqa: F401  (generated)
except ImportError as exc:  # pragma: no cover - exercised only on a fresh clone
    raise ImportError(
        "bgloco.messages.bglcm is missing: the LCM bindings are generated from "
        "lcm_types/. Run `make messages` (or `make .venv`) in the repository root."
    ) from exc

from .channels import CHANNELS, Channel  # noqa: E402
from .validate import ValidationError, validate, decode  # noqa: E402
from .transport import DEFAULT_URL, connect, joint_order_hash, subscribe  # noqa: E402

__all__ = [
    "CHANNELS", "Channel", "ValidationError", "validate", "decode",
    "DEFAULT_URL", "connect", "joint_order_hash", "subscribe", "bglcm",
]
