"""Time each injected fault to neutral thrust at the simulated servo outputs."""

from __future__ import annotations

import math
from collections.abc import Sequence

from tools.vehicle.config import Fault

__all__ = ["FaultTimer"]


class FaultTimer:
    """Per fault: did it find the motors running, and when did the outputs go neutral.

    Times come from the servo outputs' own transition (when the outputs last became
    neutral), so a stall of the simulator between that and this check does not count.
    """

    def __init__(self, faults: Sequence[Fault]) -> None:
        self.found: dict[Fault, float | None] = {f: None for f in faults}
        self.thrusting: dict[Fault, bool] = {}

    def update(self, t_s: float, control_at_s: float, neutral_at_s: float | None
               ) -> list[str]:
        """Advance to `t_s` (s since the first command); return the STATUSTEXTs to send.

        Args:
            t_s: now, s since the first command while armed (faults count from it).
            control_at_s: that first command's time, s since boot.
            neutral_at_s: when the outputs last became neutral, s since boot (None while
                thrusting).
        """
        texts = []
        for fault, found in self.found.items():
            if found is not None or t_s < fault.start_s:
                continue
            start = control_at_s + fault.start_s
            if fault not in self.thrusting:
                # Only a fault that finds the motors running says anything about neutral.
                idle = neutral_at_s is not None and neutral_at_s <= start
                self.thrusting[fault] = not idle
                if idle:
                    self.found[fault] = math.inf
                    texts.append(f"SIM fault {fault.kind} time_to_neutral_ms=idle")
                    continue
            if neutral_at_s is not None and neutral_at_s > start:
                self.found[fault] = neutral_at_s - control_at_s
                texts.append(f"SIM fault {fault.kind} "
                             f"time_to_neutral_ms={(neutral_at_s - start) * 1e3:.0f}")
            elif t_s > fault.start_s + fault.duration_s + 5.0:
                self.found[fault] = math.inf
                texts.append(f"SIM fault {fault.kind} time_to_neutral_ms=none")
        return texts
