"""Team safety: the payload ball-joint monitor (one verdict, OK / SLOW / STOP, for both robots)."""

from cqtd.safety.monitor import (PayloadMonitor, PayloadMonitorNodeConfig, SafetyConfig,
                                 SafetyLevel, SafetyStatus)

__all__ = ["PayloadMonitor", "PayloadMonitorNodeConfig", "SafetyConfig", "SafetyLevel",
           "SafetyStatus"]
