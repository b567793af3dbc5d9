"""python-can's slcan interface as the host of an slcan adapter, for
thera-canopen's tests.

slcan_peer.py PORT N  opens PORT at 1 Mbit/s, sends the frames below, then
prints (one JSON per line) the first N frames the adapter sends, and closes.
"""
import json
import sys

import can

FRAMES = [
    can.Message(arbitration_id=0x601, is_extended_id=False,
                data=bytes([0x40, 0x41, 0x60, 0x00, 0, 0, 0, 0])),
    can.Message(arbitration_id=0x000, is_extended_id=False, data=bytes([0x82, 0x00])),
    can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=bytes([9, 8, 7])),
    can.Message(arbitration_id=0x701, is_extended_id=False, is_remote_frame=True, dlc=1),
    can.Message(arbitration_id=0x080, is_extended_id=False, data=b""),
]


def main(port, n):
    bus = can.Bus(interface="slcan", channel=port, bitrate=1000000, sleep_after_open=0)
    try:
        for m in FRAMES:
            bus.send(m)
        got = 0
        while got < n:
            m = bus.recv(timeout=10)
            if m is None:
                print(json.dumps({"timeout": True}))
                break
            print(json.dumps({
                "id": m.arbitration_id,
                "extended": m.is_extended_id,
                "remote": m.is_remote_frame,
                "dlc": m.dlc,
                "data": bytes(m.data or b"").hex(),
            }), flush=True)
            got += 1
    finally:
        bus.shutdown()


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
