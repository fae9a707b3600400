"""A camera driver written in Python, publishing into the HPSG frame service.

This is the interop peer of the Rust transport (hpsg_hal::transport): it declares the
frame contract (hal/src/frame.rs, version 1) as a ctypes structure, opens the same
iceoryx2 services with the same settings, writes frames in place into shared memory and
notifies the `<service>/ready` event, exactly as a real Python camera process would.

Usage: publish_frames.py SERVICE COUNT [WIDTH HEIGHT]
Prints one JSON line per frame: {"seq", "checksum", "width", "height"} so the test can
compare what Rust received with what Python sent.
"""

import ctypes
import json
import sys
import time
import zlib

import iceoryx2 as iox2
import numpy as np

MAX_WIDTH, MAX_HEIGHT = 1280, 720
MAX_PIXELS = MAX_WIDTH * MAX_HEIGHT
FRAME_MAGIC = int.from_bytes(b"HPSG", "little")
FRAME_CONTRACT_VERSION = 1
FLAG_HAS_CHECKSUM = 1
READY_EVENT, DEAD_EVENT = 1, 254


class FrameHeader(ctypes.Structure):
    _fields_ = [
        ("magic", ctypes.c_uint32),
        ("version", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
        ("capture_time_ns", ctypes.c_uint64),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("color_format", ctypes.c_uint32),
        ("depth_format", ctypes.c_uint32),
        ("depth_scale_m", ctypes.c_float),
        ("camera_id", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("checksum", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32 * 2),
    ]


class RgbdFrame(ctypes.Structure):
    _fields_ = [
        ("header", FrameHeader),
        ("color", ctypes.c_uint8 * (MAX_PIXELS * 3)),
        ("depth", ctypes.c_uint16 * MAX_PIXELS),
    ]

    @staticmethod
    def type_name() -> str:
        return "hpsg::RgbdFrame::v1"  # == hpsg_hal::frame::FRAME_TYPE_NAME


assert ctypes.sizeof(FrameHeader) == 64
assert RgbdFrame.color.offset == 64
assert RgbdFrame.depth.offset == 64 + MAX_PIXELS * 3


def main() -> None:
    service = sys.argv[1]
    count = int(sys.argv[2])
    width = int(sys.argv[3]) if len(sys.argv) > 3 else 640
    height = int(sys.argv[4]) if len(sys.argv) > 4 else 480
    iox2.set_log_level(iox2.LogLevel.Error)
    node = (
        iox2.NodeBuilder.new()
        .config(iox2.config.default())
        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        .create(iox2.ServiceType.Ipc)
    )
    # The same settings as hpsg_hal::transport::ServiceSettings::default().
    frames = (
        node.service_builder(iox2.ServiceName.new(service))
        .publish_subscribe(RgbdFrame)
        .subscriber_max_buffer_size(2)
        .subscriber_max_borrowed_samples(2)
        .history_size(0)
        .max_publishers(2)
        .max_subscribers(3)
        .enable_safe_overflow(True)
        .open_or_create()
    )
    events = (
        node.service_builder(iox2.ServiceName.new(service + "/ready"))
        .event()
        .notifier_dead_event(iox2.EventId.new(DEAD_EVENT))
        .open_or_create()
    )
    publisher = frames.publisher_builder().max_loaned_samples(1).create()
    notifier = events.notifier_builder().default_event_id(iox2.EventId.new(READY_EVENT)).create()

    # Wait for the Rust subscriber so no frame is published into the void.
    deadline = time.monotonic() + 10
    while frames.dynamic_config.number_of_subscribers == 0 and time.monotonic() < deadline:
        time.sleep(0.01)

    n = width * height
    rng = np.random.default_rng(7)
    for seq in range(1, count + 1):
        color = rng.integers(0, 256, size=n * 3, dtype=np.uint8)
        depth = (800 + (np.arange(n, dtype=np.uint32) + seq) % 400).astype(np.uint16)
        checksum = zlib.crc32(depth.astype("<u2").tobytes(), zlib.crc32(color.tobytes()))
        sample = publisher.loan_uninit()
        frame = sample.payload().contents
        np.ctypeslib.as_array(frame.color)[: n * 3] = color
        np.ctypeslib.as_array(frame.depth)[:n] = depth
        h = frame.header
        h.magic, h.version, h.sequence = FRAME_MAGIC, FRAME_CONTRACT_VERSION, seq
        h.capture_time_ns = time.monotonic_ns()
        h.width, h.height = width, height
        h.color_format, h.depth_format = 1, 1
        h.depth_scale_m, h.camera_id = 0.001, 0
        h.flags, h.checksum = FLAG_HAS_CHECKSUM, checksum
        del frame, h
        sample.assume_init().send()
        notifier.notify()
        print(json.dumps({"seq": seq, "checksum": checksum, "width": width, "height": height}), flush=True)
        time.sleep(0.05)
    notifier.delete()
    publisher.delete()


if __name__ == "__main__":
    main()
