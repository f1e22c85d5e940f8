"""Model identification per operational state (experiments, set-membership bounds)."""

from dwqc_cli.identify.model import StateModel, Terms

__all__ = ["StateModel", "Terms"]
