"""Reading torch files the policy wrote (checkpoints, shape identifiers) without trusting them.

`torch.load(weights_only=True)` refuses pickled code; every other way a file can be wrong (missing,
truncated, corrupt, another program's file, an older layout) becomes the caller's error type with
the path and the reason, never a bare torch or pickle exception.
"""

from __future__ import annotations

import pickle
from dataclasses import fields
from pathlib import Path

import torch


def load_payload(path: Path, file_format: str | tuple[str, ...], required: tuple[str, ...], error: type[Exception],
                 not_a: str, kind: str) -> dict:
    """The dict stored at `path`, checked for `file_format` (or one of several) and the `required` keys.

    `not_a` and `kind` name the file in messages ("not a <not_a>", "corrupt or truncated <kind>",
    "<kind> lacks [...]").
    """
    if not path.is_file():
        raise error(f"no {kind} at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise error(f"{path}: refused by the safe loader (weights_only): not a {not_a} "
                    f"({str(exc).splitlines()[0]})") from None
    except Exception as exc:  # RuntimeError (zip reader), EOFError, IndexError (broken pickle stream), ...
        detail = str(exc).splitlines()[0] if str(exc) else ""
        raise error(f"{path}: corrupt or truncated {kind} ({type(exc).__name__}: {detail})") from None
    formats = (file_format,) if isinstance(file_format, str) else tuple(file_format)
    if not isinstance(payload, dict) or payload.get("format") not in formats:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        expected = " or ".join(repr(f) for f in formats)
        raise error(f"{path}: foreign file (format {found!r}, expected {expected})")
    missing = [k for k in required if k not in payload]
    if missing:
        raise error(f"{path}: {kind} lacks {missing}")
    return payload


def config_from_dict(cls, data: dict, what: str):
    """The dataclass `cls` from a stored dict; a key it does not know is a ValueError naming `what`
    (a file from a newer or foreign layout), never silently dropped."""
    unknown = sorted(set(data) - {f.name for f in fields(cls)})
    if unknown:
        raise ValueError(f"unknown {what} config keys {unknown}")
    return cls(**data)
