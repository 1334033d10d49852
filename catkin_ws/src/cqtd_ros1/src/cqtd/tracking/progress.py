"""The team's one shared progress clock along a plan (team synchronisation).

Both trackers follow the reference at ``t_ref``. The clock advances at ``rate`` = ``max_rate``
while both robots are close to their references and slows linearly to 0 as the worse of the two
lags behind, so a lagging robot holds the whole team back and the rigid payload is never
stretched:

    rate = max_rate * clip((lag_stop - lag) / (lag_stop - lag_ok), 0, 1),
    lag = max_i |p_i - r_i(t_ref)|

Plans are timed at the robots' velocity limits (minimum time, SPEC 5.2), and the trackers'
feed-forward is the plan's velocity times ``rate``: ``max_rate`` < 1 leaves the trackers'
feedback that share of each limit to correct errors with, instead of a command already at the
limit. The default 0.7 was chosen by executing plans closed-loop (``cqtd.execution``): at 1.0
the two robots' independent tracking errors broke the 0.05 m mount-distance limit on about a
quarter of the diffusion planner's plans.

``t_ref`` never runs past the plan's duration; the plan is done once ``t_ref`` reached the end
and both robots are within ``goal_tolerance`` of their final references.
"""

from typing import Optional

from pydantic import Field, model_validator

from cqtd.config import StrictModel


class ProgressConfig(StrictModel):
    """Progress-clock settings (config/planner.yaml, key ``progress``).

    ``lag_stop`` stays below the payload monitor's ``tracking_error_slow`` (0.15 m): the clock
    waits for a lagging robot before the monitor has to slow the team, and ``goal_tolerance``
    keeps the payload well inside the 0.20 m goal tolerance of SPEC 5.3.
    """


    lag_ok: float = Field(0.04, gt=0.0, le=2.0, description="m: full speed up to this lag")
    lag_stop: float = Field(0.12, gt=0.0, le=5.0, description="m: the clock holds at this lag")
    max_rate: float = Field(0.7, gt=0.0, le=1.0,
                            description="clock rate on schedule (plan time per second); < 1 "
                                        "leaves the trackers' feedback headroom in the limits")
    goal_tolerance: float = Field(0.08, gt=0.0, le=1.0,
                                  description="m: each robot this close to its last state")
    max_step: float = Field(0.2, gt=0.0, le=1.0,
                            description="s: longest wall-clock step integrated at once")

    @model_validator(mode="after")
    def _ordered(self) -> "ProgressConfig":
        if self.lag_stop <= self.lag_ok:
            raise ValueError("lag_stop (%g) must exceed lag_ok (%g)" % (self.lag_stop, self.lag_ok))
        return self


class ProgressClock:
    """Integrates ``t_ref`` (s along the plan) from wall/sim time ``now`` (s)."""

    def __init__(self, config: ProgressConfig = ProgressConfig()):
        self.cfg = config
        self.t_ref = 0.0
        self.rate = 0.0
        self.duration = 0.0
        self.done = False
        self._last: Optional[float] = None

    def reset(self, now: float, duration: float) -> None:
        """Start a new plan of ``duration`` s at ``now``."""
        self.t_ref = 0.0
        self.rate = 0.0
        self.duration = float(duration)
        self.done = False
        self._last = float(now)

    def rate_for(self, lag: float) -> float:
        c = self.cfg
        if not lag == lag:     # NaN: unknown lag holds the clock
            return 0.0
        return c.max_rate * min(1.0, max(0.0, (c.lag_stop - lag) / (c.lag_stop - c.lag_ok)))

    def update(self, now: float, lag: float, final_errors_ok: bool = False) -> float:
        """Advance to ``now`` given the worse robot's lag (m); returns ``t_ref``.

        ``final_errors_ok``: both robots are within ``goal_tolerance`` of their final states
        (checked by the caller, who knows the poses); with ``t_ref`` at the end it ends the plan.
        """
        if self._last is None:
            self._last = float(now)
        dt = min(max(0.0, float(now) - self._last), self.cfg.max_step)
        self._last = float(now)
        self.rate = 0.0 if self.done else self.rate_for(lag)
        self.t_ref = min(self.duration, self.t_ref + self.rate * dt)
        if self.t_ref >= self.duration and final_errors_ok:
            self.done = True
            self.rate = 0.0
        return self.t_ref

    def hold(self, now: float) -> None:
        """Keep ``t_ref`` (paused, stopped or no fresh poses) while time passes."""
        self._last = float(now)
        self.rate = 0.0
