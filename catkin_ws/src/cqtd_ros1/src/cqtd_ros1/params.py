"""Node parameters: a node's private params parsed once into the core's validated config model.

Every node keeps its settings in a YAML file under config/ (loaded into its private namespace by
the launch file) and describes them with a pydantic model in the ROS-free core. ``load_config``
reads ``~`` and validates it: an unknown key, a missing key or an out-of-range value is a
``ConfigError`` naming the node and key, raised at start-up -- never a surprise in the field.
"""

import warnings
from typing import Any, Dict, Type, TypeVar

import rospy
from pydantic import BaseModel, ValidationError

from cqtd.config import DeprecatedKeyWarning
from cqtd_ros1.node import namespace_robot, robot_namespace  # noqa: F401 (robot_namespace: here too)

M = TypeVar("M", bound=BaseModel)


class ConfigError(ValueError):
    """A node's parameters do not match its config model."""


#: A node's own state under its private namespace (``~runtime/...``), never config.
RUNTIME_KEY = "runtime"


def private_params(ignore=("rosdistro", "roslaunch", "run_id", "rosversion", RUNTIME_KEY)
                   ) -> Dict[str, Any]:
    """All of this node's private params as a dict (launch-level extras and the node's own
    ``~runtime/`` state dropped)."""
    ns = rospy.get_name() + "/"
    out: Dict[str, Any] = {}
    for name in rospy.get_param_names():
        if name.startswith(ns):
            key = name[len(ns):].split("/")[0]
            if key not in ignore and key not in out:
                out[key] = rospy.get_param("~" + key)
    return out


def parse_config(model: Type[M], data: Dict[str, Any], where: str) -> M:
    """Validate ``data`` against ``model``; errors name ``where`` and the key. A key given by
    its deprecated name (``StrictModel.renamed_keys``) is read as the new one and logged as a
    warning naming ``where`` and both names."""
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", DeprecatedKeyWarning)
            cfg = model.model_validate(data)
        for w in caught:
            if issubclass(w.category, DeprecatedKeyWarning):
                rospy.logwarn("%s: %s", where, w.message)
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return cfg
    except ValidationError as err:
        first = err.errors()[0]
        key = ".".join(str(p) for p in first["loc"]) or "(top level)"
        msg = {"missing": "missing key", "extra_forbidden": "unknown key"}.get(first["type"],
                                                                               first["msg"])
        raise ConfigError("%s: parameter '%s': %s" % (where, key, msg)) from err


def load_config(model: Type[M]) -> M:
    """This node's private params validated against ``model``."""
    return parse_config(model, private_params(), rospy.get_name())


def this_robot(calibration_dir: str = "", robot: str = ""):
    """The robot a per-robot node serves (``cqtd.calibration.team_robot``): its name ('' = the
    last part of the node's namespace), index in the team and calibration."""
    from cqtd.calibration import team_robot

    name = robot or namespace_robot()
    return team_robot(calibration_dir, name)
