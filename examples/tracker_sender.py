"""A tracker streamer for softctl's UDP tracker: positions in, datagrams out.

Reads "x,y" lines (mm) on stdin -- from your motion-capture SDK, a bridge, a file --
and sends each as one datagram of softctl.hil.tracker to the loop, with an
increasing frame number and this machine's clock as the timestamp. With
--key-env NAME each datagram is format v2, signed with the key in the
environment variable NAME (the loop then needs ?key_env=NAME in its URL):

    export SOFTCTL_TRACKER_KEY='a long random secret, 16+ bytes'
    my-mocap-bridge | python examples/tracker_sender.py --to 192.168.1.30:9000 --key-env SOFTCTL_TRACKER_KEY
    softctl hil run --tracker "udp://0.0.0.0:9000?from=192.168.1.20&key_env=SOFTCTL_TRACKER_KEY" ...

An empty line, or "nan,nan", is sent as an occluded frame.
"""

import argparse
import socket
import sys
import time

from softctl.hil.tracker import key_from_env, pack_datagram


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--to", required=True, help="HOST:PORT of the loop's tracker socket")
    parser.add_argument("--key-env", default=None, help="sign with the key in this environment variable")
    parser.add_argument("--first-frame", type=int, default=1)
    args = parser.parse_args(argv)
    host, _, port = args.to.rpartition(":")
    key = key_from_env(args.key_env) if args.key_env else None
    frame = args.first_frame
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for line in sys.stdin:
            try:
                x, y = (float(v) for v in line.strip().split(","))
                occluded = not (x == x and y == y)
            except ValueError:
                x = y = float("nan")
                occluded = True
            sock.sendto(pack_datagram(frame, time.time(), x, y, occluded, key=key), (host, int(port)))
            frame += 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
