"""Writing an output folder all at once: built in a hidden folder beside it, renamed into place
only when complete, so a refused or interrupted import or export leaves nothing behind."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def staged(out: Path, verb: str, error: type[Exception], never: str) -> Iterator[Path]:
    """Yield the hidden folder ``.OUT.VERB-PID`` to build ``out`` in; rename it to ``out`` when
    the block ends without an error, else delete it. ``out`` is never overwritten: if it appeared
    meanwhile, ``error`` is raised with ``never`` (what the user should do)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.{verb}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        yield tmp
        if out.exists():  # appeared while we worked: still never overwrite
            raise error(f"{out}: already exists; {never}")
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
