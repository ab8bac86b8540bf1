"""Thin-film fingertip FSRs (five, FINGERS order) read by the ForceBand microcontroller."""
