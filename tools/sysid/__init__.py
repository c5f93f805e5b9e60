"""tools.sysid: the logs `berth sysid` fits and the simulated excitation run.

Modules:
    log         read the plain CSV or a dock-sim run; write the plain CSV
    excitation  simulate_excitation: random throttle steps through the dock-sim plant
The fit itself is `control.sysid`.
"""

from tools.sysid.excitation import ExcitationConfig, simulate_excitation
from tools.sysid.log import SysidLogError, read_log, write_log

__all__ = ["ExcitationConfig", "SysidLogError", "read_log", "simulate_excitation",
           "write_log"]
