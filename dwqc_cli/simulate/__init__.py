"""The closed loop: plant + controller, recorded every control step."""

from dwqc_cli.simulate.loop import RunRecord, run_closed_loop

__all__ = ["RunRecord", "run_closed_loop"]
