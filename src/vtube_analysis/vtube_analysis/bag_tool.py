"""``vtube-bag recover BAG [--out DIR] | info BAG``: bags whose writer did not close them.

Room: command line tool (no ROS). ``recover`` reads an unclosed bag's MCAP record by record
up to the first damaged one and writes everything it could read as a complete bag (MCAP,
metadata version 9) to ``--out`` (default ``BAG.recovered``; nothing is overwritten).
``info`` prints a bag's topics and message counts and whether it was closed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rosbags.highlevel import AnyReader

from vtube_analysis.bag import BagError, is_complete, recover, typestore


def info_lines(path: Path) -> list[str]:
    with AnyReader([path], default_typestore=typestore()) as reader:
        lines = [f"{path}: {'closed' if is_complete(path) else 'NOT closed'}, "
                 f"{reader.message_count} messages, {reader.duration * 1e-9:.1f} s"]
        for conn in sorted(reader.connections, key=lambda c: c.topic):
            lines.append(f"  {conn.topic:32} {conn.msgtype:40} {conn.msgcount}")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="vtube-bag", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="verb", required=True)
    rec = sub.add_parser("recover", help="write a complete copy of an unclosed bag")
    rec.add_argument("bag", type=Path)
    rec.add_argument("--out", type=Path, help="where to write it (default: BAG.recovered)")
    info = sub.add_parser("info", help="topics and counts of a bag")
    info.add_argument("bag", type=Path)
    args = parser.parse_args(argv)
    try:
        if not args.bag.exists():
            raise BagError(f"{args.bag}: no such bag")
        if args.verb == "info":
            if not is_complete(args.bag):
                raise BagError(f"{args.bag}: not closed by its writer; run vtube-bag recover")
            print("\n".join(info_lines(args.bag)))
            return 0
        out = args.out or args.bag.with_name(args.bag.name + ".recovered")
        note = recover(args.bag, out)
    except (BagError, OSError) as exc:
        message = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        print(f"vtube-bag: error: {message}", file=sys.stderr)
        return 2
    print(f"{note.line(args.bag)}; wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
