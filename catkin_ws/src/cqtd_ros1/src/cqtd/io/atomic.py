"""Atomic file replacement: write a temporary file beside the target, then ``os.replace`` it,
so a reader (or a run killed mid-write) never sees half a file."""

import os


def write_text_atomic(path: str, text: str) -> None:
    """Replace ``path`` with ``text`` atomically."""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)
