"""python-can's candump log reader and writer, for thera-canopen's tests.

read PATH   print every message python-can reads from PATH, one JSON per line
write PATH  write a fixed set of messages to PATH with python-can's writer
"""
import json
import sys

import can


def read(path):
    with can.CanutilsLogReader(path) as reader:
        for m in reader:
            print(json.dumps({
                "t": round(m.timestamp, 6),
                "channel": m.channel,
                "id": m.arbitration_id,
                "extended": m.is_extended_id,
                "remote": m.is_remote_frame,
                "dlc": m.dlc,
                "data": bytes(m.data or b"").hex(),
            }))


MESSAGES = [
    can.Message(timestamp=1765800000.123456, arbitration_id=0x601, is_extended_id=False,
                data=bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]), channel="can0"),
    can.Message(timestamp=1765800000.5, arbitration_id=0x1234567, is_extended_id=True,
                data=bytes([0xAB, 0xCD]), channel="can0", is_rx=False),
    can.Message(timestamp=1765800001.0, arbitration_id=0x701, is_extended_id=False,
                is_remote_frame=True, dlc=1, channel="slcan0"),
    can.Message(timestamp=1765800002.000001, arbitration_id=0x080, is_extended_id=False,
                data=b"", channel="can0"),
]


def write(path):
    with can.CanutilsLogWriter(path) as writer:
        for m in MESSAGES:
            writer.on_message_received(m)
    for m in MESSAGES:
        print(json.dumps({
            "id": m.arbitration_id, "extended": m.is_extended_id,
            "remote": m.is_remote_frame, "data": bytes(m.data or b"").hex(),
            "channel": m.channel,
        }))


if __name__ == "__main__":
    {"read": read, "write": write}[sys.argv[1]](sys.argv[2])
