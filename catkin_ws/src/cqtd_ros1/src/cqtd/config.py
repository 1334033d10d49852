"""The one base of every config model in the core.

Config files are parsed once, at start-up, into frozen pydantic models derived from
``StrictModel``: an unknown key, a missing key, a wrong type (strict: no "0.5" for 0.5; ints
are fine for floats) or an out-of-range value is an error there, never a surprise in the field.
"""

from pydantic import BaseModel, ConfigDict


class StrictModel(BaseModel):
    """Frozen, strict, no extra keys."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
