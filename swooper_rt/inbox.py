"""The samples the driver tasks deliver between two control ticks (see :mod:`.samples`).

The loop drains it, the tick never calls it; the fault injectors subclass it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from swooper_rt.samples import FcStatus, ImuSample, PoseSample


@dataclass(slots=True)
class Inbox:
    """Samples the driver tasks delivered since the last control tick.

    Driver tasks append; the control tick drains. Single asyncio thread, so no
    locking. Bounded: beyond ``limit`` samples per list the oldest are dropped
    and counted (a stalled tick must not grow memory).
    """

    limit: int = 512
    mocap: list[PoseSample] = field(default_factory=list)
    imu: list[ImuSample] = field(default_factory=list)
    fc_status: FcStatus | None = None
    dropped: int = 0

    def put_mocap(self, sample: PoseSample) -> None:
        self._append(self.mocap, sample)

    def put_imu(self, sample: ImuSample) -> None:
        self._append(self.imu, sample)

    def put_fc_status(self, status: FcStatus) -> None:
        self.fc_status = status

    def _append(self, items: list, sample: object) -> None:
        items.append(sample)
        if len(items) > self.limit:
            del items[0]
            self.dropped += 1

    def drain(self) -> tuple[list[PoseSample], list[ImuSample], FcStatus | None]:
        mocap, imu, status = self.mocap, self.imu, self.fc_status
        self.mocap, self.imu = [], []
        return mocap, imu, status
