"""Operation: the scenario's controller on live measurements (:class:`Advisor`, ``dwqc
advise``) and a run's schedules out to plain EPANET (:func:`export_inp`, ``dwqc export``).
Above the pipeline (it builds the controller through it), below the API."""

from dwqc_cli.operation.advisor import Advisor, SetPoints
from dwqc_cli.operation.state import STATE_VERSION, StateError

__all__ = ["Advisor", "STATE_VERSION", "SetPoints", "StateError"]
