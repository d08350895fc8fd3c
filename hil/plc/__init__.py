"""Delta PLC: register map, pulse conversion, Modbus client, emulator and the PLC program.

With hil/backend/plc.py, the only users of pymodbus.
"""

import logging

# Failures reach the caller as PlcCommError; pymodbus's own log lines would repeat them on stderr.
logging.getLogger("pymodbus").addHandler(logging.NullHandler())
