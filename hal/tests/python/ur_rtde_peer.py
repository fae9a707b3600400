"""Independent peer: ur_rtde 1.6.5 (SDU Robotics; pinned in scripts/setup.sh) as an RTDE and
dashboard *client* of the fake UR controller (hpsg_hal::ur::FakeUr).

Usage: ur_rtde_peer.py session HOST DASHBOARD_PORT | ur_rtde_peer.py default HOST

ur_rtde's RTDEReceiveInterface always connects to port 30004 (its constructor has no port
argument), so the fake's RTDE server must listen there; DashboardClient takes a port.

`default`: RTDEReceiveInterface(HOST) with no variable list, so ur_rtde requests its whole
default recipe (which depends on the controller version it reads) and decodes every
package with its own type table; prints one JSON line of a few getters.

`session`: phase 1 prints one JSON line: the state ur_rtde decoded from the fake's data packages,
its controller timestamps half a second apart, the error ur_rtde raises for a variable the
controller answers NOT_FOUND, and the dashboard replies. It then waits for a line on stdin
(the Rust test injects a protective stop meanwhile). Phase 2 prints a second JSON line:
the state and dashboard during the stop, and after ur_rtde's unlockProtectiveStop().
"""

import json
import sys
import time

import dashboard_client
import rtde_receive

VARIABLES = [
    "timestamp",
    "actual_q",
    "actual_qd",
    "actual_TCP_pose",
    "target_q",
    "robot_mode",
    "safety_mode",
    "runtime_state",
    "safety_status_bits",
    "output_int_register_12",
]


def snapshot(r):
    s = {
        "timestamp": r.getTimestamp(),
        "actual_q": list(r.getActualQ()),
        "actual_qd": list(r.getActualQd()),
        "actual_TCP_pose": list(r.getActualTCPPose()),
        "target_q": list(r.getTargetQ()),
        "robot_mode": r.getRobotMode(),
        "safety_mode": r.getSafetyMode(),
        "runtime_state": r.getRuntimeState(),
        "protective_stopped": r.isProtectiveStopped(),
        "connected": r.isConnected(),
    }
    # ur_rtde's getter serves only registers 12-19 (0-11 belong to its control script).
    s["output_int_register_12"] = r.getOutputIntRegister(12)
    return s


def default_recipe(host):
    r = rtde_receive.RTDEReceiveInterface(host)
    out = {
        "actual_q": list(r.getActualQ()),
        "actual_TCP_pose": list(r.getActualTCPPose()),
        "actual_TCP_force": list(r.getActualTCPForce()),
        "joint_mode": list(r.getJointMode()),
        "robot_mode": r.getRobotMode(),
        "safety_mode": r.getSafetyMode(),
        "runtime_state": r.getRuntimeState(),
        "speed_scaling": r.getSpeedScaling(),
        "output_int_register_12": r.getOutputIntRegister(12),
        "output_double_register_19": r.getOutputDoubleRegister(19),
    }
    print(json.dumps(out), flush=True)
    r.disconnect()


def main():
    if sys.argv[1] == "default":
        return default_recipe(sys.argv[2])
    host, dash_port = sys.argv[2], int(sys.argv[3])
    out = {}

    # A variable the controller does not know: ur_rtde raises naming it.
    try:
        rtde_receive.RTDEReceiveInterface(host, -1.0, ["actual_q", "no_such_variable"])
        out["not_found_error"] = None
    except RuntimeError as e:
        out["not_found_error"] = str(e)

    # Frequency -1: ur_rtde picks 500 Hz for a controller major version > 3.
    r = rtde_receive.RTDEReceiveInterface(host, -1.0, VARIABLES)
    first = snapshot(r)
    time.sleep(0.5)
    second = snapshot(r)
    out["state"] = first
    out["timestamps"] = [first["timestamp"], second["timestamp"]]

    d = dashboard_client.DashboardClient(host, dash_port)
    d.connect()
    out["dashboard"] = {
        "robotmode": d.robotmode(),
        "safetymode": d.safetymode(),
        "polyscope": d.polyscopeVersion(),
        "remote": d.isInRemoteControl(),
    }
    d.powerOn()
    d.brakeRelease()
    d.closeSafetyPopup()
    print(json.dumps(out), flush=True)

    sys.stdin.readline()  # the test injects a protective stop
    time.sleep(0.05)
    stop = {"state": snapshot(r), "safetymode": d.safetymode()}
    d.unlockProtectiveStop()  # raises unless the reply is "Protective stop releasing"
    time.sleep(0.05)
    stop["after_unlock"] = {"safety_mode": r.getSafetyMode(), "safetymode": d.safetymode()}
    print(json.dumps(stop), flush=True)
    d.disconnect()
    r.disconnect()


if __name__ == "__main__":
    main()
