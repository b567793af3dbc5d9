"""python-canopen as the master of thera-canopen's simulated drive, for
thera-canopen's tests.

canopen_peer.py PORT EDS NODE  reaches node NODE through an slcan adapter on
PORT with the drive's EDS, reads and writes it by SDO (expedited and
segmented), configures its TPDO1 and RPDO1 by SDO as python-canopen does,
starts it, enables it through RPDO1 on SYNC, and prints what it saw as JSON.
"""
import json
import sys

import canopen


def main(port, eds, node_id):
    network = canopen.Network()
    network.connect(interface="slcan", channel=port, bitrate=1000000, sleep_after_open=0)
    out = {}
    try:
        node = canopen.RemoteNode(node_id, eds)
        network.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 2.0
        out["device_type"] = node.sdo[0x1000].raw
        out["name"] = node.sdo[0x1008].raw
        out["identity"] = [node.sdo[0x1018][k].raw for k in range(1, 5)]
        node.sdo[0x6060].raw = 10
        out["mode_display"] = node.sdo[0x6061].raw
        try:
            node.sdo[0x1000].raw = 5
        except canopen.SdoAbortedError as e:
            out["abort_read_only"] = e.code
        try:
            node.sdo[0x6060].raw = 11
        except canopen.SdoAbortedError as e:
            out["abort_too_high"] = e.code

        node.tpdo.read()
        node.rpdo.read()
        tpdo = node.tpdo[1]
        tpdo.clear()
        tpdo.add_variable(0x6041)
        tpdo.add_variable(0x6064)
        tpdo.trans_type = 1
        tpdo.enabled = True
        rpdo = node.rpdo[1]
        rpdo.clear()
        rpdo.add_variable(0x6040)
        rpdo.add_variable(0x6071)
        rpdo.trans_type = 1
        rpdo.enabled = True
        node.tpdo.save()
        node.rpdo.save()
        out["tpdo1_mapping"] = [node.sdo[0x1A00][k].raw for k in range(0, 3)]
        out["tpdo1_cob_id"] = node.sdo[0x1800][1].raw

        node.nmt.state = "OPERATIONAL"
        states = []
        for cw in (0x06, 0x07, 0x0F):
            rpdo["Controlword"].raw = cw
            rpdo["Target torque"].raw = -250
            rpdo.transmit()
            network.sync.transmit()
            tpdo.wait_for_reception(timeout=2.0)
            states.append(tpdo["Statusword"].raw)
        out["statuswords"] = states
        out["position"] = tpdo["Position actual value"].raw
        out["target_torque"] = node.sdo[0x6071].raw
        node.nmt.state = "PRE-OPERATIONAL"
    finally:
        network.disconnect()
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]))
