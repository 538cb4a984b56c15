"""Loading checkpoints with errors a user can act on: a missing, truncated or foreign file raises
CheckpointError naming the file and saying how to make it again (never a torch traceback)."""
from __future__ import annotations

from pathlib import Path


class CheckpointError(ValueError):
    """A checkpoint file is missing or unreadable; the message names it and how to retrain."""


def load_checked(loader, path, *args, retrain: str | None = None, **kwargs):
    """loader(path, *args, **kwargs), with a missing or corrupt file turned into CheckpointError."""
    path = Path(path)
    how = retrain or ("delete it and run the command that trained it again (the closed loop retrains "
                      "what is missing)")
    if not path.exists():
        raise CheckpointError(f"{path}: missing ({how})")
    try:
        return loader(path, *args, **kwargs)
    except CheckpointError:
        raise
    except Exception as e:  # noqa: BLE001 - torch raises many kinds for a cut or foreign file
        raise CheckpointError(f"{path}: unreadable checkpoint ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); "
                              f"the file is truncated or not from this code: {how}") from e
