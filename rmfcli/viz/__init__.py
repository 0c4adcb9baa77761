"""Recordings: one rerun logger (``rerun_log``) with a do-nothing twin."""
