"""`grasp_cell view`: watch a cell learn in Rerun: the camera, point cloud, heightmaps, Q maps, actions and outcomes
on a sim-time and an attempt timeline, in a browser (`--web`, for a headless machine over an SSH tunnel) or saved
to an .rrd file (`--save`, opened later with `rerun FILE.rrd`).

Live (no PATH): subscribes to the cell of the root namespace, `--cells N` fleet cells (/cell_0 ...) or the
`--namespaces` given, on the exported ROS_DOMAIN_ID (or `--domain-id`). Offline: PATH is a bag (`grasp_cell
record`), a run directory (its CSVs, and its bag if it was recorded) or a recording saved before (.rrd). Needs the `view` extra
(`pip install .[view]`, `make view-deps`). What is logged where: msgs_doc/viewer.md.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path

from cell_contract import names


def add_arguments(parser) -> None:
    parser.add_argument("path", nargs="?", help="a bag, a run directory or a saved recording (.rrd) to view offline "
                        "(default: the live cell)")
    parser.add_argument("--web", action="store_true", help="serve the web viewer on localhost and print its address "
                        "(the default when --save is not given)")
    parser.add_argument("--save", metavar="FILE.rrd", help="write the recording to this .rrd file")
    parser.add_argument("--web-port", type=int, default=0, help="the web viewer's port (default: a free one)")
    parser.add_argument("--grpc-port", type=int, default=0, help="the port of the relay the page reads the "
                        "recording from (default: a free one); tunnel both ports to view from another machine")
    parser.add_argument("--cells", type=int, help="a fleet of N cells: /cell_0 ... /cell_{N-1}, one entity tree each")
    parser.add_argument("--namespaces", help="the cells' namespaces instead, comma-separated (e.g. a,b)")
    parser.add_argument("--remap", action="append", metavar="NAME:=NEW", help="read a topic under another name, "
                        "e.g. camera/color/image_raw:=/my_camera/image (relative: under the cell's namespace); repeatable")
    parser.add_argument("--compressed", action="store_true", help="live: read the compressed camera transport "
                        "instead of the raw images")
    parser.add_argument("--domain-id", type=int, help="live: the DDS domain (default: ROS_DOMAIN_ID)")
    parser.add_argument("--silence", type=float, default=None, help="live: say when a topic that had messages has "
                        "none for this many seconds (default 20)")
    parser.add_argument("--duration", type=float, default=0.0, help="live: stop after this many seconds "
                        "(default 0: until Ctrl-C)")
    parser.add_argument("--hold", action="store_true", help="offline with --web: keep serving after the files are "
                        "read, until Ctrl-C (the default with --web)")


def _say(text: str) -> None:
    print(f"grasp_cell view: {text}", flush=True)


def _namespaces(args) -> list[str]:
    if args.namespaces:
        return names.cell_namespaces(args.namespaces)
    if args.cells:
        return names.cell_namespaces(args.cells)
    return [""]


def _wait(stop: threading.Event, duration: float) -> None:
    deadline = time.monotonic() + duration if duration > 0 else None
    while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
        stop.wait(0.2)


def main(args) -> int:
    try:
        import rerun  # noqa: F401 - the optional extra
    except ImportError:
        print("grasp_cell view needs Rerun: pip install '.[view]' (or make view-deps)", file=sys.stderr)
        return 2
    from .stream import ViewerStream

    try:
        namespaces = _namespaces(args)
    except ValueError as error:
        raise SystemExit(f"grasp_cell view: {error}") from None
    path = Path(args.path) if args.path else None
    if path is not None and not path.exists():
        raise SystemExit(f"grasp_cell view: {path} does not exist")
    web = args.web or not args.save
    roots = [names.cell_label(ns) if ns else "" for ns in namespaces] if path is None else [""]
    stream = ViewerStream(roots, web=web, save=Path(args.save) if args.save else None, web_port=args.web_port,
                          grpc_port=args.grpc_port)
    if stream.address:
        _say(f"web viewer at {stream.address}")
    if args.save:
        _say(f"recording to {args.save}")
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        if path is None:
            return _live(args, stream, namespaces, stop)
        return _offline(args, stream, path, stop, web)
    finally:
        stream.close()
        _say("stopped")


def _live(args, stream, namespaces, stop) -> int:
    from .live import DEFAULT_TOPICS, SILENCE_S, LiveViewer, parse_remaps

    try:
        remaps = parse_remaps(args.remap)
    except ValueError as error:
        raise SystemExit(f"grasp_cell view: {error}") from None
    topics = DEFAULT_TOPICS
    if args.compressed:
        topics = tuple(names.COLOR_IMAGE_COMPRESSED if t == names.COLOR_IMAGE else
                       names.DEPTH_IMAGE_COMPRESSED if t == names.DEPTH_IMAGE else t for t in topics)
    viewer = LiveViewer(stream.rec, namespaces, remaps, topics, silence_s=args.silence or SILENCE_S,
                        domain_id=args.domain_id, say=_say)
    cells = ", ".join(ns or "/" for ns in namespaces)
    _say(f"listening to {cells} ({len(viewer.topics)} topics each); Ctrl-C to stop")
    try:
        _wait(stop, args.duration)
    finally:
        viewer.close()
        counts = viewer.messages()
        _say(f"logged {sum(counts.values())} messages: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return 0


def _offline(args, stream, path: Path, stop, web: bool) -> int:
    from .offline import Offline, is_bag, is_run_dir

    reader = Offline(stream.rec, say=_say)
    if path.suffix == ".rrd":  # a recording saved before (`--save`, a viewed run's view.rrd), served again
        stream.rec.log_file_from_path(path)
    elif is_run_dir(path):
        reader.run_dir(path)
    elif is_bag(path):
        reader.bag(path)
    else:
        raise SystemExit(f"grasp_cell view: {path} is neither a bag (metadata.yaml, .mcap, .db3), a run directory "
                         "(outcomes.csv, attempts.csv) nor a recording (.rrd)")
    if path.suffix != ".rrd":
        _say(f"read {sum(reader.coverage.counts.values())} items from {path} into {len(reader.cells)} cell(s)")
    if web and (args.hold or not args.save):
        _say("serving until Ctrl-C")
        _wait(stop, args.duration)
    return 0
