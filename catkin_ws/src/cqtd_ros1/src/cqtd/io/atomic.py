"""Atomic file replacement: write a temporary file beside the target, then ``os.replace`` it,
so a reader (or a run killed mid-write) never sees half a file.

    with replacing(path) as tmp:       # write the new content to ``tmp`` ...
        torch.save(state, tmp)
    # ... ``path`` now holds it; on an exception ``path`` is untouched and ``tmp`` removed.
"""

import contextlib
import os
from typing import Iterator


@contextlib.contextmanager
def replacing(path: str, suffix: str = "") -> Iterator[str]:
    """The temporary path to write ``path``'s new content to; it replaces ``path`` when the
    block ends without an exception. ``suffix`` ends the temporary name (``".npz"`` for numpy's
    savez, which appends it otherwise)."""
    tmp = path + ".tmp" + suffix
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


def write_text_atomic(path: str, text: str) -> None:
    """Replace ``path`` with ``text`` atomically."""
    with replacing(path) as tmp:
        with open(tmp, "w") as f:
            f.write(text)
