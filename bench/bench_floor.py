"""Benchmark: the CPU floor of rclpy at 1 kHz, nodes that only move the run's messages.

Run: python bench/bench_floor.py [--seconds 10] [--depth 5000] [--plant-loop timer|thread|rcl]
     [--no-switch] [--no-recorder] [--priority 50]

Four processes in the topology of a real-time run (plant, controller,
trajectory, recorder), each a bare rclpy node on the EventsExecutor that the
nodes use, with the same topics, message types, raw (CDR bytes) messages and
QoS (reliable, KEEP_LAST ``--depth``), SCHED_FIFO and locked memory as in a
real-time run (``--priority``), but no law, no integration, no
bookkeeping: the plant publishes a JointState every 1 ms and takes torques,
the controller answers each state with a torque (and a switch torque), the
trajectory publishes a JointState reference every 1 ms, the recorder takes
all four streams. What each process costs here (CPU per cent of one core,
``time.process_time`` over the window, every thread) is what no change to
uaman's own Python can go below while it runs on rclpy's executor.
``--plant-loop thread``: the plant's 1 ms loop on a thread of its own (sleep
to the next slot) instead of an rclpy timer; ``rcl``: that thread takes the
torques and publishes the state through rcl itself (ctypes on the rcl
handles of rclpy's publisher and subscription, no executor in the plant),
what a compiled loop around rcl would cost at least. Prints figures and ``uptime``, asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import threading
import time

from uaman_tools.domains import node_env, pick_domain


def _rcl_loop(pub, sub, wire, count, stop: threading.Event) -> None:
    """The plant's 1 ms loop through rcl (ctypes): sleep to the slot, take every torque, publish.

    No executor, no rclpy call per message: the serialized state goes out by
    rcl_publish_serialized_message, the torques come in by
    rcl_take_serialized_message on the subscriptions' rcl handles.
    """
    import ctypes

    path = next(line.split()[-1] for line in open('/proc/self/maps') if line.rstrip().endswith('/librcl.so'))
    rcl = ctypes.CDLL(path)  # the library rclpy loaded

    class Uint8Array(ctypes.Structure):  # rcutils_uint8_array_t (rcl_serialized_message_t)
        _fields_ = [('buffer', ctypes.c_void_p), ('buffer_length', ctypes.c_size_t),
                    ('buffer_capacity', ctypes.c_size_t), ('allocator', ctypes.c_void_p * 5)]

    msg_p = ctypes.POINTER(Uint8Array)
    rcl.rcl_publish_serialized_message.argtypes = [ctypes.c_void_p, msg_p, ctypes.c_void_p]
    rcl.rcl_take_serialized_message.argtypes = [ctypes.c_void_p, msg_p, ctypes.c_void_p, ctypes.c_void_p]
    out_buf, in_buf = ctypes.create_string_buffer(256), ctypes.create_string_buffer(256)
    out = Uint8Array(ctypes.cast(out_buf, ctypes.c_void_p), 0, 256)
    inm = Uint8Array(ctypes.cast(in_buf, ctypes.c_void_p), 0, 256)
    info = ctypes.create_string_buffer(1024)  # rmw_message_info_t, room to spare
    p_pub, p_sub = pub.handle.pointer, sub.handle.pointer
    take, publish = rcl.rcl_take_serialized_message, rcl.rcl_publish_serialized_message
    t0, k = time.monotonic(), 0
    while not stop.is_set():
        k += 1
        delay = t0 + k * 0.001 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        while (ret := take(p_sub, ctypes.byref(inm), info, None)) == 0:
            count[0] += 1
        if ret != 401:  # RCL_RET_SUBSCRIPTION_TAKE_FAILED: none left
            raise RuntimeError(f'rcl_take_serialized_message returned {ret}')
        data = wire.pack(k * 1_000_000, (0.1, 0.2), (0.0, 0.0), (0.0, 0.0))
        ctypes.memmove(out_buf, data, len(data))
        out.buffer_length = len(data)
        publish(p_pub, ctypes.byref(out), None)


def _node(role: str, args: argparse.Namespace, out) -> None:
    """Run one skeleton node for warm-up + ``args.seconds``; put its CPU figures on ``out``."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from uaman_ros import realtime
    from uaman_ros.wire import JointStateWire

    rclpy.init()
    node = rclpy.create_node(role)
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=args.depth,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    wire = JointStateWire(('q1', 'q2'))
    f64 = bytes(4) + bytes(8)  # CDR header + one double (zero), as the controller sends
    count = [0]
    stop = threading.Event()  # the rcl loop's: set and joined before the handles go
    loop: threading.Thread | None = None
    ex = EventsExecutor()
    if not (role == 'plant' and args.plant_loop == 'rcl'):  # rcl: the loop takes the torques itself
        ex.add_node(node)

    def on_any(msg) -> None:
        count[0] += 1

    if role == 'plant':
        pub = node.create_publisher(JointState, 'state', qos)
        sub = node.create_subscription(Float64, 'torque', on_any, qos, raw=True)
        k = [0]

        def tick() -> None:
            k[0] += 1
            pub.publish(wire.pack(k[0] * 1_000_000, (0.1, 0.2), (0.0, 0.0), (0.0, 0.0)))
        if args.plant_loop == 'timer':
            node.create_timer(0.001, tick)
        elif args.plant_loop == 'rcl':
            loop = threading.Thread(target=_rcl_loop, args=(pub, sub, wire, count, stop), daemon=True)
            loop.start()
        else:
            def paced() -> None:
                t0 = time.monotonic()
                while not stop.is_set():
                    k_next = k[0] + 1
                    delay = t0 + k_next * 0.001 - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    tick()
            loop = threading.Thread(target=paced, daemon=True)
            loop.start()
    elif role == 'controller':
        pub = node.create_publisher(Float64, 'torque', qos)
        sw = node.create_publisher(Float64, 'switch_torque', qos) if args.switch else None

        def on_state(msg) -> None:
            count[0] += 1
            pub.publish(f64)
            if sw is not None:
                sw.publish(f64)
        node.create_subscription(JointState, 'state', on_state, qos, raw=True)
        node.create_subscription(JointState, 'reference', on_any, qos, raw=True)
    elif role == 'trajectory':
        pub = node.create_publisher(JointState, 'reference', qos)
        k = [0]

        def ref() -> None:
            k[0] += 1
            pub.publish(wire.pack(k[0] * 1_000_000, (0.1, 0.2), (0.0, 0.0), (0.0, 0.0)))
        node.create_timer(0.001, ref)
    else:
        for topic, typ in (('state', JointState), ('torque', Float64), ('switch_torque', Float64),
                           ('reference', JointState)):
            node.create_subscription(typ, topic, on_any, qos, raw=True)
    if args.priority > 0:
        res = realtime.enable(args.priority)  # as the nodes' go_realtime: every thread, memory locked
        if res.warning:
            print(f'{role}: {res.warning}', flush=True)
    realtime.keep_gc_out_of_the_loop()
    t_end = time.monotonic() + args.warmup + args.seconds
    c0 = w0 = None
    n0 = 0
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.1)
        if c0 is None and time.monotonic() >= t_end - args.seconds:
            c0, w0, n0 = time.process_time(), time.monotonic(), count[0]
    c1, w1 = time.process_time(), time.monotonic()
    stop.set()
    if loop is not None:
        loop.join()
    out.put({'role': role, 'cpu_percent': 100.0 * (c1 - c0) / (w1 - w0),
             'messages_per_s': (count[0] - n0) / (w1 - w0)})
    node.destroy_node()
    rclpy.try_shutdown()


def main() -> None:
    """Start the four skeleton processes on a free domain and print what each cost."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--seconds', type=float, default=10.0)
    ap.add_argument('--warmup', type=float, default=3.0)
    ap.add_argument('--depth', type=int, default=5000, help='KEEP_LAST depth (the nodes: 5000)')
    ap.add_argument('--plant-loop', choices=('timer', 'thread', 'rcl'), default='timer',
                    help="the plant's 1 ms loop: an rclpy timer, a thread of its own, or a thread "
                         'calling rcl directly (ctypes; no executor in the plant)')
    ap.add_argument('--no-switch', dest='switch', action='store_false', help='no switch_torque topic')
    ap.add_argument('--no-recorder', dest='recorder', action='store_false')
    ap.add_argument('--priority', type=int, default=50,
                    help='SCHED_FIFO priority of every thread, as the nodes in realtime (0: off)')
    ap.add_argument('--domain', type=int, default=None)
    args = ap.parse_args()
    os.environ.update(node_env(args.domain if args.domain is not None else pick_domain()))
    ctx = mp.get_context('spawn')
    out = ctx.Queue()
    roles = ['plant', 'controller', 'trajectory'] + (['recorder'] if args.recorder else [])
    procs = [ctx.Process(target=_node, args=(r, args, out)) for r in roles]
    for p in procs:
        p.start()
    res = {}
    for _ in procs:
        r = out.get(timeout=args.warmup + args.seconds + 60)
        res[r['role']] = r
    for p in procs:
        p.join(timeout=10)
    print(f'uptime: {subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()}')
    print(f'depth {args.depth}, plant loop {args.plant_loop}, switch_torque {args.switch}, '
          f'priority {args.priority}, '
          f'{args.seconds:g} s window after {args.warmup:g} s')
    for r in roles:
        print(f"  {r:11} CPU {res[r]['cpu_percent']:5.1f} % of a core, "
              f"{res[r]['messages_per_s']:7.0f} messages taken per s")
    print(json.dumps({r: round(res[r]['cpu_percent'], 1) for r in roles}))


if __name__ == '__main__':
    main()
