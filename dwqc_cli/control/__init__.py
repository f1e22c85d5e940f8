"""Controllers. Every controller is an object with ``make_step(time_s, measurements)`` returning
booster values (mg/L; MASS boosters mg/min) in scenario booster order, or None to leave the
plant's sources as they are."""

from dwqc_cli.control.base import Controller, ConstantControl, NoControl, build_controller

__all__ = ["ConstantControl", "Controller", "NoControl", "build_controller"]

# model-based controllers register themselves with build_controller on import
from dwqc_cli.control import pi as _pi  # noqa: E402,F401
from dwqc_cli.control import rfmpc as _rfmpc  # noqa: E402,F401
from dwqc_cli.control import dssrfmpc as _dssrfmpc  # noqa: E402,F401
