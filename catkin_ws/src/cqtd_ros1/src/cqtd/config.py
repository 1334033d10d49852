"""The one base of every config model in the core.

Config files are parsed once, at start-up, into frozen pydantic models derived from
``StrictModel``: an unknown key, a missing key, a wrong type (strict: no "0.5" for 0.5; ints
are fine for floats) or an out-of-range value is an error there, never a surprise in the field.

A renamed key stays readable under its old name for a while: a model lists
``renamed_keys = {"old": "new"}``; the old key is read as the new one with a
``DeprecatedKeyWarning`` naming both (the ROS nodes log it: ``cqtd_ros1.params``), and giving
both is an error.
"""

import warnings
from typing import Any, ClassVar, Dict

from pydantic import BaseModel, ConfigDict, model_validator


class DeprecatedKeyWarning(UserWarning):
    """A config uses a key's old name; it is read as the new one."""


class StrictModel(BaseModel):
    """Frozen, strict, no extra keys; old names of renamed keys read as the new (warned)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    #: old key -> new key, for keys renamed in this model (deprecated aliases)
    renamed_keys: ClassVar[Dict[str, str]] = {}

    @model_validator(mode="before")
    @classmethod
    def _read_renamed_keys(cls, data: Any) -> Any:
        if not cls.renamed_keys or not isinstance(data, dict):
            return data
        out = dict(data)
        for old, new in cls.renamed_keys.items():
            if old not in out:
                continue
            if new in out:
                raise ValueError("'%s' and '%s' both given: '%s' is the deprecated name of '%s'; "
                                 "give '%s' only" % (old, new, old, new, new))
            out[new] = out.pop(old)
            warnings.warn("%s: key '%s' is deprecated, renamed '%s' (read as '%s')"
                          % (cls.__name__, old, new, new), DeprecatedKeyWarning, stacklevel=2)
        return out
