"""Delta PLC: register map, pulse conversion, Modbus client, emulator and the PLC program (with hil/backend/plc.py, the only users of pymodbus)."""
