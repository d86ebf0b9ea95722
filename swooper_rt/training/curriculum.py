"""Stage 1 yaw curriculum: the initial yaw error range starts narrow (0 deg) and widens by
``step_deg`` each time position tracking is reliable over a window of episodes."""

from __future__ import annotations

from swooper_rt.training.config import CurriculumConfig


class YawCurriculum:
    """Range (deg) of the initial yaw error; feed it every finished episode."""

    def __init__(self, cfg: CurriculumConfig) -> None:
        self.cfg = cfg
        self.range_deg = min(cfg.start_deg, cfg.max_deg)
        self._hits = 0
        self._episodes = 0
        self.widenings = 0
        self.frozen = False
        """Set by evaluations: episodes are still counted, the range never changes."""

    @property
    def at_max(self) -> bool:
        return self.range_deg >= self.cfg.max_deg

    def record(self, tracked: bool) -> bool:
        """One finished episode (``tracked``: ended within d_dist of its target).
        Returns True when this episode completed a window that widened the range."""
        self._episodes += 1
        self._hits += bool(tracked)
        if self._episodes < self.cfg.window:
            return False
        rate = self._hits / self._episodes
        self._hits = self._episodes = 0
        if rate >= self.cfg.threshold and not self.at_max and not self.frozen:
            self.range_deg = min(self.range_deg + self.cfg.step_deg, self.cfg.max_deg)
            self.widenings += 1
            return True
        return False
