"""Fingertip force sensing on the gripper: Paxini PX-6AX sensors through paxini-sdk, a generic serial
fallback, and a simulated source; all reduced to one grip force."""
