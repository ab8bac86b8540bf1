"""Pseudo-terminal emulators of the ForceBand devices, streaming the synthetic subject in real time."""
