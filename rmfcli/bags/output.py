"""Outputs never half-written: kept here for the modules that import it; see ``rmfcli.outputs``."""

from __future__ import annotations

from rmfcli.outputs import atomic_path, check_distinct, write_json, write_text

__all__ = ["atomic_path", "check_distinct", "write_json", "write_text"]
