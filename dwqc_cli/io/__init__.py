"""Low-level input/output shared by every layer: atomic writes, output-target safety, and the
verified on-disk cache. Imports nothing from dwqc except :mod:`dwqc_cli.errors`."""

from dwqc_cli.io.atomic import atomic_write_bytes, atomic_write_text, pid_alive
from dwqc_cli.io.outputs import (BATCH_MARKER, RUN_MARKER, check_output_target,
                                 check_report_target, is_dwqc_batch, is_dwqc_report, is_dwqc_run)

__all__ = ["BATCH_MARKER", "RUN_MARKER", "atomic_write_bytes", "atomic_write_text", "check_output_target", "check_report_target",
           "is_dwqc_batch", "is_dwqc_report", "is_dwqc_run", "pid_alive"]
