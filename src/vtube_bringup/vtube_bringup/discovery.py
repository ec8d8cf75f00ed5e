"""``vtube-discovery-server [--port 11811]``: a Fast DDS discovery server for networks where
multicast does not carry discovery (Wi-Fi, most of all).

Room: process set-up. These wheels have no ``fastdds`` tool, but any participant can be the
server: this process writes a Fast DDS XML profile whose default participant is a
``SERVER`` with the GUID prefix ROS 2 gives server 0, listening on ``--address:--port``,
points Fast DDS at it and holds one node until Ctrl-C. On every other machine set

    export ROS_DISCOVERY_SERVER=<this host's address>:11811

(every ROS 2 process then discovers through it, unicast only). ``vtube-launch
--discovery-server`` starts one and sets the variable for its children.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

#: GUID prefix of discovery server 0 in ROS_DISCOVERY_SERVER (Fast DDS's convention).
SERVER_PREFIX = "44.53.00.5f.45.50.52.4f.53.49.4d.41"
DEFAULT_PORT = 11811
#: How long a stopping server may take to shut down before it exits regardless [s].
SHUTDOWN_GRACE = 3.0

PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<dds>
  <profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
    <participant profile_name="vtube_discovery_server" is_default_profile="true">
      <rtps>
        <prefix>{prefix}</prefix>
        <builtin>
          <discovery_config>
            <discoveryProtocol>SERVER</discoveryProtocol>
          </discovery_config>
          <metatrafficUnicastLocatorList>
            <locator>
              <udpv4>
                <address>{address}</address>
                <port>{port}</port>
              </udpv4>
            </locator>
          </metatrafficUnicastLocatorList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def server_profile(address: str, port: int) -> str:
    """The XML profile of a discovery server."""
    return PROFILE.format(prefix=SERVER_PREFIX, address=address, port=port)


def _exit_with_parent() -> None:
    """A server started by a launcher that is killed outright must not outlive it: the
    launcher's PDEATHSIG asks it to stop, and if it is still there SHUTDOWN_GRACE later (its
    shutdown hung, or the request never reached Python), a watch thread ends it."""
    parent = os.getppid()
    if parent == 1:
        return  # started by init or a service manager: no launcher to outlive

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        time.sleep(SHUTDOWN_GRACE)
        os._exit(0)

    threading.Thread(target=watch, daemon=True).start()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="vtube-discovery-server",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--address", default="0.0.0.0",
                        help="address to listen on (default: every interface)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help=f"UDP port (default {DEFAULT_PORT})")
    args = parser.parse_args(argv)
    if not 0 < args.port < 65536:
        print(f"vtube-discovery-server: error: --port: must be in 1..65535, got {args.port}",
              file=sys.stderr)
        return 2
    _exit_with_parent()
    with tempfile.TemporaryDirectory() as tmp:
        profile = Path(tmp) / "discovery_server.xml"
        profile.write_text(server_profile(args.address, args.port))
        # This process is the server: it must not itself be a client of one.
        os.environ.pop("ROS_DISCOVERY_SERVER", None)
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile)
        os.environ["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
        # Fast DDS as the profile says: LOCALHOST or OFF would make rmw_fastrtps replace the
        # profile's transports, and the server could not open its port.
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
        import rclpy
        from rclpy._rclpy_pybind11 import RCLError
        from rclpy.signals import SignalHandlerOptions

        rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
        stop = []
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, lambda *_: stop.append(True))
        try:
            node = rclpy.create_node("vtube_discovery_server")
        except RCLError:
            print(f"vtube-discovery-server: error: cannot listen on {args.address}:"
                  f"{args.port} (port in use, or not an address of this host)",
                  file=sys.stderr)
            rclpy.try_shutdown()
            return 1
        print(f"vtube-discovery-server: serving discovery on {args.address}:{args.port}; "
              f"set ROS_DISCOVERY_SERVER=<this host>:{args.port} on every machine",
              file=sys.stderr, flush=True)
        try:
            while not stop:
                time.sleep(0.2)
        finally:
            # Fast DDS's server can hang in its shutdown when told to stop as its parent
            # dies (PDEATHSIG): give it SHUTDOWN_GRACE, then leave regardless, so that no
            # server outlives the lab it served.
            def close() -> None:
                node.destroy_node()
                rclpy.try_shutdown()

            closer = threading.Thread(target=close, daemon=True)
            closer.start()
            closer.join(SHUTDOWN_GRACE)
            if closer.is_alive():
                print("vtube-discovery-server: shutdown hung; exiting", file=sys.stderr,
                      flush=True)
                os._exit(0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
