"""Execution backends: the Backend protocol, the simulator and the PLC."""
