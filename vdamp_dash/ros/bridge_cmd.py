"""``vdamp ros-bridge --device D``: a ROS 2 robot on rmw_zenoh as vdamp device D, and the damping
estimates back as a ROS 2 topic (see :mod:`vdamp_dash.ros.bridge` and docs/ros2.md).

With no ``--connect`` (nor ``--zenoh-config``) the bridge connects to rmw_zenoh's router on
``tcp/localhost:7447``, as every ROS 2 process on rmw_zenoh does. It runs the estimator for
``D`` itself (``--no-estimator`` when a ``vdamp estimator`` runs already) and, with ``--dash``,
the dashboard: ``vdamp ros-bridge --device arm --dash`` is the one command for a live robot.
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
from contextlib import ExitStack

from vdamp_dash.errors import CliError

HELP = "bridge a ROS 2 robot on rmw_zenoh: its JointStates as a device, the damping back to ROS"

log = logging.getLogger("vdamp.ros-bridge")

#: where rmw_zenoh's router listens (rmw_zenoh_cpp/config/DEFAULT_RMW_ZENOH_ROUTER_CONFIG.json5)
RMW_ZENOH_ROUTER = "tcp/localhost:7447"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vdamp_dash.dashboard.web_flags import add_web_arguments
    from vdamp_dash.live.zenoh_conf import add_zenoh_arguments

    parser.add_argument("--device", required=True, help="the vdamp device name D to publish as")
    parser.add_argument(
        "--joint-states",
        default="/joint_states",
        metavar="TOPIC",
        help="the sensor_msgs/JointState topic to read (default /joint_states)",
    )
    parser.add_argument(
        "--joints",
        default=None,
        metavar="a,b",
        help="the joints, by name, comma-separated (default: those of the first JointState)",
    )
    parser.add_argument(
        "--damping-topic",
        default="/vdamp/damping",
        metavar="TOPIC",
        help="the ROS 2 topic the damping is published on (default /vdamp/damping)",
    )
    parser.add_argument(
        "--msg-type",
        choices=("joint_state", "float64_multi_array"),
        default="joint_state",
        help="the damping's message type: sensor_msgs/JointState (effort = damping, one name "
        "per joint; default) or std_msgs/Float64MultiArray",
    )
    parser.add_argument(
        "--torque-sign",
        type=float,
        choices=(-1.0, 1.0),
        default=1.0,
        metavar="-1|1",
        help="torque = SIGN * effort (default 1)",
    )
    parser.add_argument(
        "--domain-id",
        type=int,
        default=None,
        metavar="N",
        help="the ROS domain id (default $ROS_DOMAIN_ID, else 0)",
    )
    parser.add_argument(
        "--ros-distro",
        choices=("auto", "humble", "jazzy"),
        default="auto",
        help="type hashes as Humble (TypeHashNotSupported) or Jazzy and later (RIHS01); auto "
        "(default): as the first JointState received",
    )
    parser.add_argument(
        "--node-name", default="vdamp_bridge", help="the ROS 2 node name (default vdamp_bridge)"
    )
    parser.add_argument(
        "--no-estimator",
        action="store_true",
        help="do not run the estimator in this process (a vdamp estimator runs elsewhere)",
    )
    parser.add_argument("--dash", action="store_true", help="also serve the dashboard")
    parser.add_argument(
        "--log-level",
        default="info",
        choices=("debug", "info", "warning", "error"),
        help="least severe log messages shown, on stderr (default info)",
    )
    add_zenoh_arguments(parser)
    add_web_arguments(parser)


def _domain(args: argparse.Namespace) -> int:
    if args.domain_id is not None:
        value, flag = args.domain_id, "--domain-id"
    else:
        text = os.environ.get("ROS_DOMAIN_ID", "").strip() or "0"
        if not text.isdigit():
            raise CliError(f"ROS_DOMAIN_ID={text!r}: must be an integer in [0, 232]")
        value, flag = int(text), "ROS_DOMAIN_ID"
    if not 0 <= value <= 232:
        raise CliError(f"{flag} {value}: must be in [0, 232] (ROS 2 domain ids)")
    return value


def run(args: argparse.Namespace) -> int:
    from vdamp_dash import wire
    from vdamp_dash.live.service import settle, setup_logging, stop_on_signals
    from vdamp_dash.live.zenoh_conf import open_session
    from vdamp_dash.ros.bridge import RosBridge

    setup_logging(args.log_level)
    try:
        wire.check_device(args.device)
    except wire.WireError as exc:
        raise CliError(f"--device {args.device!r}: {str(exc).partition(':')[2].strip()}") from None
    joints = None
    if args.joints is not None:
        joints = [j.strip() for j in args.joints.split(",")]
        if not all(joints) or len(set(joints)) != len(joints):
            raise CliError(f"--joints {args.joints!r}: distinct joint names, comma-separated")
    domain = _domain(args)
    if args.dash:
        from vdamp_dash.dashboard.web_flags import (
            URL_LINE,
            check_port_free,
            check_web_arguments,
        )

        check_web_arguments(args)
        check_port_free(args.host, args.port)
    if not args.connect and not args.zenoh_config:
        args.connect = [RMW_ZENOH_ROUTER]
    settle()
    stop = threading.Event()
    with open_session(args) as session, stop_on_signals(stop), ExitStack() as stack:
        try:
            bridge = RosBridge(
                session,
                args.device,
                joint_states=args.joint_states,
                damping_topic=args.damping_topic,
                joints=joints,
                msg_type=args.msg_type,
                torque_sign=args.torque_sign,
                domain=domain,
                distro=args.ros_distro,
                node_name=args.node_name,
            )
        except ValueError as exc:
            raise CliError(str(exc)) from None
        services = []
        if not args.no_estimator:
            from vdamp_dash.live.estimator_service import EstimatorService

            services.append(
                ("estimator", stack.enter_context(EstimatorService(session, device=args.device)))
            )
        if args.dash:
            from vdamp_dash.dashboard.app import dashboard_from_args

            dash = stack.enter_context(dashboard_from_args(session, args, title="vdamp ros-bridge"))
            print(f"{URL_LINE['ros-bridge']}{dash.url}", flush=True)
        stack.enter_context(bridge)
        print(
            f"vdamp ros-bridge: {args.joint_states} as device {args.device}, damping on "
            f"{args.damping_topic} (domain {domain}, via {', '.join(args.connect or ['the config'])}; "
            "Ctrl-C to stop)",
            flush=True,
        )
        while not stop.wait(0.5):
            if bridge.error is not None:
                raise CliError(f"the bridge stopped: {bridge.error}")
            for name, service in services:
                if service.error is not None:
                    raise CliError(f"the {name} stopped: {service.error}")
    return 0
