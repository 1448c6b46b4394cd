"""MAVLink 2 signing key files, read the same way by the vehicle (the SITL's endpoint) and the ground side.

A key file holds the 32-byte secret of MAVLink 2 message signing (the MAVLink
"Message Signing" spec: a SHA-256 based signature with a 32-byte secret key),
either as the raw 32 bytes or as 64 hex digits (surrounding whitespace
ignored, so ``openssl rand -hex 32 > mav.key`` makes one). Reading a key
needs no pymavlink; whoever reads it names its own config field in the error.
"""

from __future__ import annotations

from pathlib import Path

KEY_BYTES = 32  # MAVLink 2 signing: the secret key is 32 bytes


def read_signing_key(path: str | Path) -> bytes:
    """The 32-byte secret in ``path``: 32 raw bytes, or 64 hex digits (whitespace ignored).

    Raises OSError when the file cannot be read and ValueError when it holds neither form.
    """
    data = Path(path).read_bytes()
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass  # 64 characters that are not hex digits: refused below
    if len(data) == KEY_BYTES:
        return data
    raise ValueError(f"{path}: want {KEY_BYTES} bytes or {2 * KEY_BYTES} hex digits, got {len(data)} bytes")
