"""Files written whole: to a temporary file beside the target, then renamed over it, so an interrupted write
(Ctrl-C, a kill, a full disk) leaves the old file or the new one, never a part of one."""

from __future__ import annotations

import os


def replace_file(path: str, data: str | bytes) -> None:
    """Writes `data` (text or bytes) to `path` through `path`.tmp and an atomic rename."""
    tmp = f"{path}.tmp"
    with open(tmp, "wb" if isinstance(data, bytes) else "w") as f:
        f.write(data)
    os.replace(tmp, path)
