"""The five keys once all called ``pose_timeout`` (issue 21), one name per meaning; the old name
still reads as the new one with a warning naming it, and both at once is an error."""


import pytest
import yaml
from pydantic import ValidationError

from cqtd.command.teleop import TeamTeleopConfig
from cqtd.config import DeprecatedKeyWarning
from cqtd.estimation import PoseEkfNodeConfig
from cqtd.planning.transport import TransportConfig
from cqtd.safety.monitor import SafetyConfig
from cqtd.tracking.controller import TrackerNodeConfig

from repo_paths import ROOT  # noqa: E402

CONFIG = ROOT / "catkin_ws" / "src" / "cqtd_ros1" / "config"

#: model, new key, a value other than the default, the shipped yaml and where the key sits in it
RENAMED = [
    (TrackerNodeConfig, "pose_stale_s", 0.7, "tracker.yaml", ()),
    (TeamTeleopConfig, "pose_stale_s", 0.9, "teleop.yaml", ("team_teleop",)),
    (SafetyConfig, "pose_age_stop_s", 0.8, "safety.yaml", ("thresholds",)),
    (PoseEkfNodeConfig, "absolute_pose_timeout", 2.5, "ekf.yaml", ()),
    (TransportConfig, "pose_hold_s", 0.6, "planner.yaml", ()),
]
IDS = [m.__name__ for m, *_ in RENAMED]


@pytest.mark.parametrize("model, new, value, _yaml, _path", RENAMED, ids=IDS)
def test_the_old_key_still_works_and_warns_naming_the_new(model, new, value, _yaml, _path):
    with pytest.warns(DeprecatedKeyWarning, match="'pose_timeout' is deprecated, renamed '%s'"
                      % new):
        cfg = model.model_validate({"pose_timeout": value})
    assert getattr(cfg, new) == value
    assert not hasattr(cfg, "pose_timeout")


@pytest.mark.parametrize("model, new, value, _yaml, _path", RENAMED, ids=IDS)
def test_both_names_at_once_is_an_error(model, new, value, _yaml, _path):
    with pytest.raises(ValidationError, match="both given.*give '%s' only" % new):
        model.model_validate({"pose_timeout": value, new: value})


@pytest.mark.parametrize("model, new, value, yaml_name, path", RENAMED, ids=IDS)
def test_the_shipped_yaml_uses_the_new_name_with_the_same_number(model, new, value, yaml_name,
                                                                 path):
    data = yaml.safe_load((CONFIG / yaml_name).read_text())
    for key in path:
        data = data[key]
    assert "pose_timeout" not in data
    assert data[new] == model.model_fields[new].default     # SPEC numbers unchanged


def test_the_planner_yaml_uses_pose_hold_s():
    data = yaml.safe_load((CONFIG / "planner.yaml").read_text())
    assert "pose_timeout" not in data and data["pose_hold_s"] == 0.3


def test_the_new_name_gives_no_warning(recwarn):
    TrackerNodeConfig.model_validate({"pose_stale_s": 0.3})
    assert not [w for w in recwarn if issubclass(w.category, DeprecatedKeyWarning)]
