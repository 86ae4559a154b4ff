"""Is a file a policy checkpoint at all? A cheap look at its name and container, before it is registered.

Both formats are zip archives with one root folder: a torch.export program (``.pt2``) holds
``<root>/archive_format`` and ``<root>/models/``; TorchScript (``.pt``) holds ``<root>/code/`` and
``<root>/constants.pkl``. Nothing in the file is unpickled or run here (the loader validates the
rest when the run acts); this only keeps a typo or ``/etc/passwd`` out of the catalog.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

CHECKPOINT_SUFFIXES = (".pt2", ".pt")
HOW_TO_SAVE = ("save a torch.export program with torch.export.save(torch.export.export(model, example_inputs), "
               "'policy.pt2'), or TorchScript with torch.jit.script(model).save('policy.pt')")


def checkpoint_file_problem(path: str | Path) -> str | None:
    """Why ``path`` is not a checkpoint file (a sentence naming it and the fix), or None if it looks like one."""
    path = Path(path)
    if not path.is_file():
        return f"{path} does not exist or is not a file (check the path)"
    if path.suffix not in CHECKPOINT_SUFFIXES:
        return (f"{path} is not a checkpoint: its name must end in .pt2 (torch.export) or .pt (TorchScript); "
                + HOW_TO_SAVE)
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
    except (zipfile.BadZipFile, OSError, ValueError):
        return f"{path} is not a checkpoint (not a torch archive: empty, truncated or another kind of file); " + HOW_TO_SAVE
    inner = {name.split("/", 1)[1] for name in names if "/" in name}
    if path.suffix == ".pt2":
        if "archive_format" not in inner or not any(name.startswith("models/") for name in inner):
            return f"{path} is a zip archive but not a torch.export program; " + HOW_TO_SAVE
    elif not any(name.startswith("code/") for name in inner) or "constants.pkl" not in inner:
        return (f"{path} is a torch archive but not TorchScript (a torch.save of weights or a state_dict is not a "
                "policy); " + HOW_TO_SAVE)
    return None
