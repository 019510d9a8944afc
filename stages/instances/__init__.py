"""Instances stage: construction layouts -> sequences of task instances (O1', O2', base)."""
