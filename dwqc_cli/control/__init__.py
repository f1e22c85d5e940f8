"""Controllers, one module per role in the loop (do-mpc style):

* ``base`` — the protocol (``make_step(time_s, measurements)`` -> booster values in mg/L,
  MASS boosters mg/min, scenario order; or None to leave the plant's sources), the baselines
  and what it hands back after the run; ``factory`` — :func:`build_controller`;
* ``inputs`` — what the factory is given (:class:`ControllerInputs`); ``registry`` — one
  registration per controller type (``builtin``: the built-in ones; ``external``: your own
  class, ``type: python``);
* ``safety`` — the safety zone, resolved once; ``estimation`` — the output-bias estimate;
  ``prediction`` — the models' prediction matrices; ``zone``/``zoneqp`` — the zone QP;
  ``feasibility`` — feasible-set boxes and their intersection;
* ``pi``, ``rfmpc`` — PI and the (de)centralised RFMPC; ``agents``, ``cooperation``,
  ``switching``, ``supervisor``, ``dssrfmpc`` — the distributed softly switched RFMPC.
"""

from dwqc_cli.control.base import ConstantControl, Controller, ControllerOutputs, NoControl
from dwqc_cli.control.factory import build_controller
from dwqc_cli.control.inputs import ControllerInputs, StateInfo, states_from_partition
from dwqc_cli.control.registry import (CONTROLLERS, ControllerType, controller_type, needs,
                                       register_controller)
from dwqc_cli.control import builtin  # noqa: F401,E402  (registers the built-in types)
from dwqc_cli.control.safety import resolve_safety_zone

__all__ = ["CONTROLLERS", "ConstantControl", "Controller", "ControllerInputs",
           "ControllerOutputs", "ControllerType", "NoControl", "StateInfo", "build_controller",
           "controller_type", "needs", "register_controller", "resolve_safety_zone",
           "states_from_partition"]
