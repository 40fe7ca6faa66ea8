"""Loading resloco's torch checkpoints with a one-line error for a file that is not one."""

from __future__ import annotations

import os
import pickle
import zipfile


def load_checkpoint(path: str, what: str, keys: tuple[str, ...] = (), hint: str = "") -> dict:
    """The dict saved at ``path``; ``what`` names it in errors ("policy checkpoint"), ``keys`` are the
    entries it must have, ``hint`` how to make one. A missing file, a file torch cannot read and a dict
    without those keys each raise a one-line ValueError."""
    import torch

    if not os.path.isfile(path):
        raise ValueError(f"{what} {path!r} does not exist" + (f"; {hint}" if hint else ""))
    try:
        ck = torch.load(path, weights_only=False, map_location="cpu")
    except (pickle.UnpicklingError, zipfile.BadZipFile, EOFError, RuntimeError, ValueError, AttributeError,
            ImportError, IndexError, KeyError, TypeError) as e:
        raise ValueError(f"{what} {path!r} is not a resloco checkpoint ({type(e).__name__})") from None
    missing = [k for k in keys if not isinstance(ck, dict) or k not in ck]
    if missing:
        raise ValueError(f"{what} {path!r} is not a resloco checkpoint (no {missing[0]!r} entry)")
    return ck
