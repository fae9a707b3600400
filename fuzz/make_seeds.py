#!/usr/bin/env python3
"""Writes the seed corpora of the fuzz targets (fuzz/corpus/TARGET/*) from the wire formats'
own specifications, independently of the Rust encoders: RTDE packages as the UR RTDE guide
lays them out, Modbus RTU frames with their CRC-16 as the Robotiq 2F-85 manual shows them,
frames as DESIGN.md's 64-byte header, device-link lines as hal/src/link documents them, and
the repository's own cell and calibration files and reference model. Run from the repository root;
the corpora are committed, so this only runs again when a format changes."""

import os
import shutil
import struct
import zlib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CORPUS = os.path.join(ROOT, "fuzz", "corpus")


def put(target, name, data):
    d = os.path.join(CORPUS, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())


# --- frames: now_ns, two headers, payload --------------------------------------------
def header(seq, t_ns, w, h, scale=0.001, flags=0, checksum=0, magic=b"HPSG", version=1):
    return struct.pack("<4sIQQIIIIfIII2I", magic, version, seq, t_ns, w, h, 1, 1, scale, 0, flags, checksum, 0, 0)


def frames():
    now = 10_000_000_000
    w, h = 8, 6
    color = bytes((i * 37) % 256 for i in range(w * h * 3))
    depth = b"".join(struct.pack("<H", 600 + i) for i in range(w * h))
    crc = zlib.crc32(color + depth)
    put("frame_header", "two-good", struct.pack("<Q", now) + header(1, now - 1_000_000, w, h) + header(2, now, w, h) + color)
    put("frame_header", "checksummed", struct.pack("<Q", now) + header(5, now, w, h, flags=1, checksum=crc) + header(6, now, w, h) + color)
    put("frame_header", "backwards", struct.pack("<Q", now) + header(9, now, w, h) + header(3, now, w, h) + color)
    put("frame_header", "stale", struct.pack("<Q", now) + header(1, now - 900_000_000, w, h) + header(2, now + 90_000_000, w, h) + color)
    put("frame_header", "bad-magic", struct.pack("<Q", now) + header(1, now, w, h, magic=b"XXXX") + header(2, now, 2000, 2, version=2) + color)


# --- RTDE: u16 size (big-endian, header included), u8 type, payload ------------------
def rtde(kind, payload=b""):
    return struct.pack(">HB", 3 + len(payload), ord(kind)) + payload


OUTPUT_TYPES = "DOUBLE,VECTOR6D,VECTOR6D,VECTOR6D,VECTOR6D,VECTOR6D,INT32,INT32,UINT32,INT32,INT32"


def rtde_seeds():
    # controller → client (direction byte 0), read 7 bytes at a time
    handshake = (
        rtde("V", b"\x01")
        + rtde("v", struct.pack(">IIII", 5, 15, 0, 123))
        + rtde("O", b"\x01" + OUTPUT_TYPES.encode())
        + rtde("I", b"\x02INT32,INT32,DOUBLE,DOUBLE,DOUBLE,DOUBLE,DOUBLE,DOUBLE,DOUBLE,DOUBLE,DOUBLE")
        + rtde("S", b"\x01")
    )
    data = struct.pack(">d", 12.5) + struct.pack(">30d", *[0.1 * i for i in range(30)]) + struct.pack(">iiIii", 7, 7, 2, 3, 2)
    put("rtde_packages", "controller-session", b"\x00\x07" + handshake + rtde("U", b"\x01" + data) + rtde("M", b"\x05hello\x03urc\x02"))
    # client → controller (direction byte 1)
    cmd = struct.pack(">ii", 4, 1) + struct.pack(">9d", 0.0, -1.57, 1.57, -1.57, -1.57, 0.0, 0.5, 1.0, 0.0)
    client = (
        rtde("V", struct.pack(">H", 2))
        + rtde("v")
        + rtde("O", struct.pack(">d", 500.0) + b"timestamp,actual_q")
        + rtde("I", b"input_int_register_24,input_double_register_24")
        + rtde("S")
        + rtde("U", b"\x02" + cmd)
        + rtde("P")
    )
    put("rtde_packages", "client-session", b"\x01\x40" + client)


# --- Modbus RTU: unit, function, data, CRC-16 (poly 0xA001, little-endian) ----------
def crc16(b):
    crc = 0xFFFF
    for x in b:
        crc ^= x
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return struct.pack("<H", crc)


def rtu(b):
    return b + crc16(b)


def modbus():
    put("modbus_rtu", "read-input-request", rtu(bytes.fromhex("0904 07D0 0003".replace(" ", ""))))
    put("modbus_rtu", "read-holding-request", rtu(bytes.fromhex("090307D00001")))
    put("modbus_rtu", "read-response", rtu(bytes.fromhex("090406F90000FF0000")))
    put("modbus_rtu", "activate-request", rtu(bytes.fromhex("091003E8000306010000000000")))
    put("modbus_rtu", "write-request", rtu(bytes.fromhex("091003E8000306090000FFFFFF")))
    put("modbus_rtu", "write-response", rtu(bytes.fromhex("091003E80003")))
    put("modbus_rtu", "exception", rtu(bytes.fromhex("099002")))


# --- device link: one JSON line ------------------------------------------------------
LINK = [
    '{"id":1,"request":{"op":"hello","version":2,"channel":"command"}}',
    '{"id":1,"ok":{"hello":{"version":2,"device":"mujoco-twin"}}}',
    '{"id":2,"request":{"op":"arm_state"}}',
    '{"id":3,"request":{"op":"move_linear","target":[0.0,-1.57,1.57,-1.57,-1.57,0.0],"options":{"speed":0.25,"acceleration":1.2,"timeout_s":10.0,"force_limit_n":null}}}',
    '{"id":4,"err":{"kind":"protective_stop","message":"collision","protective_stop":{"at_s":1.5}}}',
    '{"id":5,"request":{"op":"twin","request":{"twin":"reset","seed":7}}}',
    '{"id":6,"ok":{"twin":{"truth":{"success":true,"collision":false,"scene_changed":true,"objects_remaining":3}}}}',
    '{"id":7,"ok":{"clock":12.25}}',
    '{"id":8,"request":{"op":"gripper_move","command":{"position":255,"speed":128,"force":64}}}',
]


def link():
    for i, line in enumerate(LINK):
        put("link_messages", f"line-{i}", line + "\n")


# --- labelling requests: selector, path and query, 0, body ---------------------------
def label():
    put("label_requests", "next", bytes([2]) + b"?name=ada")
    put("label_requests", "label-page", bytes([1]) + b"?name=ada")
    put("label_requests", "stats", bytes([5]))
    put("label_requests", "picture", bytes([6]) + b"1/0/before")
    put("label_requests", "heightmap", bytes([7]) + b"1/color")
    submit = b'{"name":"ada","state":1,"order":[0,1,2,3],"deciding_rule":3,"duration_ms":4000}'
    put("label_requests", "submit", bytes([0x80 | 0x40 | 3]) + b"\x00" + submit)
    skip = b'{"name":"bob","state":2,"skip":true,"duration_ms":900}'
    put("label_requests", "skip", bytes([0x80 | 0x40 | 3]) + b"\x00" + skip)


def files():
    shutil.copy(os.path.join(ROOT, "calib", "cells", "sim.toml"), os.path.join(CORPUS, "calibration_toml", "sim.toml"))
    for cell in ["sim.toml", "ur5e.toml"]:
        shutil.copy(os.path.join(ROOT, "cells", cell), os.path.join(CORPUS, "cell_toml", cell))
    shutil.copy(os.path.join(ROOT, "models", "shipped", "reference-fcn.onnx"), os.path.join(CORPUS, "onnx_contract", "reference-fcn.onnx"))


if __name__ == "__main__":
    for t in ["calibration_toml", "cell_toml", "onnx_contract"]:
        os.makedirs(os.path.join(CORPUS, t), exist_ok=True)
    frames()
    rtde_seeds()
    modbus()
    link()
    label()
    files()
