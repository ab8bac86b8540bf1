"""OpenBCI Cyton (ADS1299) serial protocol and session."""
