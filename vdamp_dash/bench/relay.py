"""The baseline of ``vdamp bench pipeline``: a bare Python Zenoh relay in place of the estimator.

``python -m vdamp_dash.bench.relay --device D [zenoh flags]`` republishes every payload of
``vdamp/D/sample`` unchanged on ``vdamp/D/estimate``, from a direct callback with the estimator
service's publisher options (``DROP``, not express). Measured like the estimator, it shows what the
machine, Python and Zenoh cost before any estimation: the estimator's latency is reported as a
ratio to it. Stops on SIGTERM or Ctrl-C.
"""

from __future__ import annotations

import argparse
import threading

import zenoh

from vdamp_dash import wire
from vdamp_dash.live.service import stop_on_signals
from vdamp_dash.live.zenoh_conf import add_zenoh_arguments, open_session


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m vdamp_dash.bench.relay")
    parser.add_argument("--device", required=True)
    parser.add_argument("--log-level", default="warning")
    add_zenoh_arguments(parser)
    args = parser.parse_args(argv)
    stop = threading.Event()
    with open_session(args) as session, stop_on_signals(stop):
        pub = session.declare_publisher(
            wire.estimate_key(args.device),
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.DROP,
        )

        def relay(sample: zenoh.Sample) -> None:
            pub.put(sample.payload.to_bytes())

        with session.declare_subscriber(
            wire.sample_key(args.device), zenoh.handlers.Callback(relay, indirect=False)
        ):
            while not stop.wait(0.1):
                pass
        pub.undeclare()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
