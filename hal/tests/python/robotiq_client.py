"""Independent peer: pymodbus (pinned in scripts/setup.sh) as a Modbus RTU *client* of the
fake Robotiq 2F-85 (hpsg_hal::robotiq::FakeRobotiq) on a pseudo-terminal.

Usage: robotiq_client.py PORT. Activates, closes at full speed and force, reads the status
with FC04 and FC03, provokes an exception, and prints one JSON line with what it saw.
Written against the pymodbus 3.8 API (`slave=` keyword; renamed in later minors).
"""

import json
import sys
import time

from pymodbus.client import ModbusSerialClient
from pymodbus.framer import FramerType

UNIT = 9


def status(client, fc=4):
    read = client.read_input_registers if fc == 4 else client.read_holding_registers
    r = read(0x07D0, count=3, slave=UNIT)
    if r.isError():
        raise RuntimeError(f"status read failed: {r}")
    b0 = r.registers[0] >> 8
    return {
        "gact": b0 & 1,
        "ggto": (b0 >> 3) & 1,
        "gsta": (b0 >> 4) & 3,
        "gobj": (b0 >> 6) & 3,
        "gflt": (r.registers[1] >> 8) & 0x0F,
        "gpr": r.registers[1] & 0xFF,
        "gpo": r.registers[2] >> 8,
        "registers": list(r.registers),
    }


def wait(client, done, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        s = status(client)
        if done(s):
            return s
        time.sleep(0.05)
    raise RuntimeError(f"timed out; last status {s}")


def main():
    port = sys.argv[1]
    client = ModbusSerialClient(port, framer=FramerType.RTU, baudrate=115200, bytesize=8, parity="N", stopbits=1, timeout=1, retries=1)
    if not client.connect():
        raise RuntimeError(f"cannot open {port}")
    out = {}
    for regs in ([0x0000, 0, 0], [0x0100, 0, 0]):  # clear, then rACT
        w = client.write_registers(0x03E8, regs, slave=UNIT)
        if w.isError():
            raise RuntimeError(f"write failed: {w}")
    out["write_echo"] = [w.address, w.count]
    out["activated"] = wait(client, lambda s: s["gsta"] == 3)
    client.write_registers(0x03E8, [0x0900, 0x00FF, 0xFFFF], slave=UNIT)  # close, full speed/force
    out["closed"] = wait(client, lambda s: s["gpr"] == 0xFF and s["gobj"] != 0)
    out["fc03"] = status(client, fc=3)
    e = client.read_input_registers(0x0000, count=1, slave=UNIT)
    out["exception"] = getattr(e, "exception_code", None) if e.isError() else None
    client.close()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
