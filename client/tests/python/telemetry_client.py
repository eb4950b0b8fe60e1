"""A foreign iceoryx2 client of an rtdrive instance, in Python (PyPI iceoryx2 0.10.0).

It reads what docs/runtime.md ("Services") names for gateways: the states and the commands on
`rtdrive/<instance>/telemetry/state` and `.../telemetry/command`, with the payloads' own type
names and layouts written out here independently of the Rust definitions. With `stop` it then
sends what `rtdrive stop` sends, a Stop setpoint on `rtdrive/<instance>/setpoint`. It prints one
JSON line: what it received and sent. Exit 0, or 3 when the iceoryx2 package is missing (the
caller skips).

usage: telemetry_client.py ROOT_PATH PREFIX INSTANCE SECONDS [stop]
"""
import os
import ctypes
import json
import sys
import time

try:
    import iceoryx2 as iox
except ImportError as e:  # the caller reports it and skips
    print(f"no iceoryx2: {e}", file=sys.stderr)
    sys.exit(3)


class StateSample(ctypes.Structure):
    _fields_ = [("seq", ctypes.c_uint64), ("t_pub_ns", ctypes.c_uint64),
                ("sim_time_s", ctypes.c_double), ("x", ctypes.c_double),
                ("y", ctypes.c_double), ("theta", ctypes.c_double), ("v", ctypes.c_double),
                ("omega", ctypes.c_double), ("wheel_speed_r", ctypes.c_double),
                ("wheel_speed_l", ctypes.c_double), ("flags", ctypes.c_uint32),
                ("incarnation", ctypes.c_uint32)]

    @staticmethod
    def type_name() -> str:
        return "rtdrive.StateSample.v1"


class WheelTorqueCommand(ctypes.Structure):
    _fields_ = [("seq", ctypes.c_uint64), ("answers_seq", ctypes.c_uint64),
                ("t_release_ns", ctypes.c_uint64), ("t_publish_ns", ctypes.c_uint64),
                ("u", ctypes.c_double * 2), ("kind", ctypes.c_uint32), ("mode", ctypes.c_uint32),
                ("flags", ctypes.c_uint32), ("incarnation", ctypes.c_uint32),
                ("origin", ctypes.c_uint64)]

    @staticmethod
    def type_name() -> str:
        return "rtdrive.WheelTorqueCommand.v2"


class Setpoint(ctypes.Structure):
    _fields_ = [("seq", ctypes.c_uint64), ("t_sent_ns", ctypes.c_uint64),
                ("goal", ctypes.c_double * 3), ("reference", ctypes.c_double * 5),
                ("velocity", ctypes.c_double * 2), ("pose", ctypes.c_double * 3),
                ("kind", ctypes.c_uint32), ("flags", ctypes.c_uint32),
                ("sender_pid", ctypes.c_uint32), ("law", ctypes.c_uint32),
                ("variant", ctypes.c_uint32), ("reserved", ctypes.c_uint32)]

    @staticmethod
    def type_name() -> str:
        return "rtdrive.Setpoint.v2"


SETPOINT_STOP = 3


def main() -> None:
    root, prefix, instance, seconds = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
    send_stop = sys.argv[5:] == ["stop"]
    assert ctypes.sizeof(StateSample) == 88 and ctypes.sizeof(WheelTorqueCommand) == 72
    assert ctypes.sizeof(Setpoint) == 144
    config = iox.config.default()
    config.global_cfg.root_path = iox.Path.new(root)
    config.global_cfg.prefix = iox.FileName.new(prefix)
    node = (iox.NodeBuilder.new().config(config)
            .name(iox.NodeName.new(f"rtdrive-bench-{instance}-python"))
            .create(iox.ServiceType.Ipc))

    def subscriber(kind, payload):
        name = iox.ServiceName.new(f"rtdrive/{instance}/telemetry/{kind}")
        svc = node.service_builder(name).publish_subscribe(payload).open()
        return svc.subscriber_builder().create()

    states = subscriber("state", StateSample)
    commands = subscriber("command", WheelTorqueCommand)
    got = {"states": 0, "commands": 0, "state_seq_increasing": True, "incarnations": [],
           "origins": [], "last_state_seq": None, "max_command_answers": 0}
    last = None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        while True:
            sample = states.receive()
            if sample is None:
                break
            s = sample.payload().contents
            got["states"] += 1
            if last is not None and s.seq <= last:
                got["state_seq_increasing"] = False
            last = s.seq
            if s.incarnation not in got["incarnations"]:
                got["incarnations"].append(s.incarnation)
            sample.delete()
        while True:
            sample = commands.receive()
            if sample is None:
                break
            c = sample.payload().contents
            got["commands"] += 1
            got["max_command_answers"] = max(got["max_command_answers"], c.answers_seq)
            if c.origin not in got["origins"]:
                got["origins"].append(c.origin)
            sample.delete()
        time.sleep(0.002)
    got["last_state_seq"] = last
    got["stop_sent"] = False
    if send_stop:
        name = iox.ServiceName.new(f"rtdrive/{instance}/setpoint")
        publisher = node.service_builder(name).publish_subscribe(Setpoint).open().publisher_builder().create()
        stop = Setpoint(seq=1, t_sent_ns=time.clock_gettime_ns(time.CLOCK_MONOTONIC),
                        kind=SETPOINT_STOP, sender_pid=os.getpid())
        sample = publisher.loan_uninit()
        sample = sample.write_payload(stop)
        sample.send()
        got["stop_sent"] = True
        # The controller's setpoint thread takes it within a millisecond; stay that long.
        time.sleep(0.1)
    print(json.dumps(got))


if __name__ == "__main__":
    main()
