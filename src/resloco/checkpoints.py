"""Loading resloco's torch checkpoints safely, with a one-line error for a file that is not one.

Every checkpoint is read with ``torch.load(weights_only=True)``: tensors, numbers, strings, lists and
dicts only, so a downloaded file cannot run code when it is loaded. Checkpoints written by this version
carry ``{"kind": ..., "schema": SCHEMA}`` (:func:`stamp`): under ``"resloco"`` for π_RD, under rsl_rl's
``"infos"`` for π_RF.
"""

from __future__ import annotations

import os
import pickle
import zipfile

SCHEMA = 1
"""Checkpoint layout version this code writes and reads (checkpoints without one are the layout 1)."""
KINDS = {"pi_rf": "π_RF (resloco train)", "pi_rd": "π_RD (resloco fit-rd)"}
_KEYS = {"pi_rf": ("actor_state_dict",), "pi_rd": ("state_dict", "history", "hidden_dims")}


def stamp(kind: str) -> dict:
    """The metadata a checkpoint of ``kind`` carries."""
    if kind not in KINDS:
        raise ValueError(f"checkpoint kind {kind!r} is not known; allowed: {', '.join(KINDS)}")
    return {"kind": kind, "schema": SCHEMA}


def _meta(ck: dict) -> dict | None:
    m = ck.get("resloco")
    if m is None and isinstance(ck.get("infos"), dict):
        m = ck["infos"].get("resloco")
    return m if isinstance(m, dict) else None


def _kind_of(ck: dict) -> str | None:
    m = _meta(ck)
    if m is not None and m.get("kind") in KINDS:
        return m["kind"]
    return next((k for k, keys in _KEYS.items() if all(x in ck for x in keys)), None)


def load_checkpoint(path: str, what: str, keys: tuple[str, ...] = (), hint: str = "",
                    kind: str | None = None) -> dict:
    """The dict saved at ``path``; ``what`` names it in errors ("policy checkpoint"), ``keys`` are the
    entries it must have, ``hint`` how to make one, ``kind`` the checkpoint kind expected (a key of
    ``KINDS``). A missing file, a file torch cannot read safely, a newer schema, a checkpoint of another
    kind and a dict without those keys each raise a one-line ValueError naming the file."""
    import torch

    if not os.path.isfile(path):
        raise ValueError(f"{what} {path!r} does not exist" + (f"; {hint}" if hint else ""))
    try:
        ck = torch.load(path, weights_only=True, map_location="cpu")
    except (pickle.UnpicklingError, zipfile.BadZipFile, EOFError, RuntimeError, ValueError, AttributeError,
            ImportError, IndexError, KeyError, TypeError, OSError) as e:
        raise ValueError(f"{what} {path!r} is not a resloco checkpoint, or not a safe one ({type(e).__name__})"
                         ) from None
    if not isinstance(ck, dict):
        raise ValueError(f"{what} {path!r} is not a resloco checkpoint (a {type(ck).__name__}, not a dict)")
    m = _meta(ck)
    if m is not None and isinstance(m.get("schema"), int) and m["schema"] > SCHEMA:
        raise ValueError(f"{what} {path!r} has checkpoint schema {m['schema']}; this version of resloco "
                         f"reads up to {SCHEMA}")
    if kind is not None:
        got = _kind_of(ck)
        if got is not None and got != kind:
            raise ValueError(f"{what} {path!r} is a {KINDS[got]} checkpoint; expected a {KINDS[kind]} one")
    missing = [k for k in keys if k not in ck]
    if missing:
        raise ValueError(f"{what} {path!r} is not a resloco checkpoint (no {missing[0]!r} entry)")
    return ck
