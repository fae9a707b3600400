"""Independent peer: pymodbus (pinned in scripts/setup.sh) as a Modbus RTU *server*
simulating the Robotiq 2F-85's registers, for hpsg_hal::robotiq::Robotiq2f85 to talk to.

Usage: robotiq_server.py PORT OBJECT_AT. Unit 9; FC16 writes at 0x03E8 (rACT, rGTO, rPR,
rSP, rFR), FC03/FC04 reads at 0x07D0 (gACT, gGTO, gSTA, gOBJ, gFLT, gPR, gPO, gCU).
Activation takes 0.2 s; the fingers move at 255 counts per 0.5 s and stop at OBJECT_AT
(a gPO value; -1 for no object) while closing. Runs until killed.
Written against the pymodbus 3.8 API (ModbusServerContext(slaves=..., single=False)).
"""

import logging
import sys
import time

from pymodbus.datastore import ModbusServerContext
from pymodbus.datastore.context import ModbusBaseSlaveContext
from pymodbus.framer import FramerType
from pymodbus.server import StartSerialServer


class Gripper(ModbusBaseSlaveContext):
    def __init__(self, object_at):
        self.object_at = object_at
        self.req = [0, 0, 0]
        self.gsta = 0
        self.activated_at = None
        self.pos = 0.0
        self.target = 0
        self.gobj = 0
        self.moving = False
        self.t = time.monotonic()

    def _update(self):
        now = time.monotonic()
        dt, self.t = now - self.t, now
        if self.gsta == 1 and now >= self.activated_at:
            self.gsta = 3
        if self.moving:
            step = 510.0 * dt
            if self.target > self.pos:
                stop = self.object_at if 0 <= self.object_at < self.target else self.target
                self.pos = min(self.pos + step, stop)
                if self.pos >= stop:
                    self.moving, self.gobj = False, (2 if stop != self.target else 3)
            else:
                self.pos = max(self.pos - step, self.target)
                if self.pos <= self.target:
                    self.moving, self.gobj = False, 3

    def validate(self, fc_as_hex, address, count=1):
        if fc_as_hex in (3, 4):
            return 0x07D0 <= address and address + count <= 0x07D3
        return 0x03E8 <= address and address + count <= 0x03EB

    def getValues(self, fc_as_hex, address, count=1):
        self._update()
        act, gto = self.req[0] >> 8 & 1, self.req[0] >> 11 & 1
        gobj = self.gobj if gto else 0
        regs = [(act | gto << 3 | self.gsta << 4 | gobj << 6) << 8, self.target, int(round(self.pos)) << 8]
        first = address - 0x07D0
        return regs[first:first + count]

    def setValues(self, fc_as_hex, address, values):
        self._update()
        first = address - 0x03E8
        self.req[first:first + len(values)] = list(values)
        act, gto = self.req[0] >> 8 & 1, self.req[0] >> 11 & 1
        if not act:
            self.gsta, self.moving = 0, False
        elif self.gsta == 0:
            self.gsta, self.activated_at = 1, time.monotonic() + 0.2
        if gto and self.gsta == 3:
            target = self.req[1] & 0xFF
            if target != self.target or (not self.moving and self.gobj == 0):
                self.target, self.moving, self.gobj = target, True, 0
        elif not gto:
            self.moving = False


def main():
    logging.basicConfig(level=logging.ERROR)
    port, object_at = sys.argv[1], int(sys.argv[2])
    context = ModbusServerContext(slaves={9: Gripper(object_at)}, single=False)
    print("serving", flush=True)
    StartSerialServer(context=context, framer=FramerType.RTU, port=port, baudrate=115200, bytesize=8, parity="N", stopbits=1)


if __name__ == "__main__":
    main()
