"""Where the recording goes: a web viewer served on localhost, an .rrd file, or both; and the layout it opens with."""

from __future__ import annotations

import socket
import urllib.parse
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

APPLICATION_ID = "grasp_cell"


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as probe:
        probe.bind((host, 0))
        return probe.getsockname()[1]


def blueprint(roots: list[str]) -> rrb.Blueprint:
    """One tab per cell: the 3D scene, the camera, heightmaps and Q maps, and the outcome and metric curves."""
    tabs = []
    for root in roots:
        base = f"/{root}" if root else ""
        images = rrb.Grid(
            rrb.Spatial2DView(origin=f"{base}/world/camera/image", name="camera"),
            rrb.Spatial2DView(origin=f"{base}/heightmap/color", name="heightmap colour + action"),
            rrb.Spatial2DView(origin=f"{base}/heightmap/depth", name="heightmap depth"),
            rrb.Spatial2DView(origin=f"{base}/q_maps/grasp", name="Q grasp (best rotation)"),
            rrb.Spatial2DView(origin=f"{base}/q_maps/push", name="Q push (best rotation)"),
            rrb.Spatial2DView(origin=f"{base}/q_maps/chosen", name="Q chosen rotation + action"))
        curves = rrb.Vertical(
            rrb.TimeSeriesView(origin=f"{base}/outcomes", name="outcomes"),
            rrb.TimeSeriesView(origin=f"{base}/metrics", name="policy metrics"),
            rrb.TextLogView(origin=f"{base}/outcomes", name="outcome log"))
        tabs.append(rrb.Horizontal(rrb.Spatial3DView(origin=f"{base}/world", name="world"), images, curves,
                                   column_shares=[2, 3, 2], name=root or "cell"))
    return rrb.Blueprint(tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs), collapse_panels=True)


class ViewerStream:
    """The recording stream with its sinks: `web` serves a gRPC relay and the web viewer on localhost (`address`
    is the page to open), `save` writes an .rrd file; with both, the stream feeds the relay and the file."""

    def __init__(self, roots: list[str], web: bool = False, save: Path | None = None, web_port: int = 0,
                 grpc_port: int = 0, host: str = "127.0.0.1") -> None:
        if not web and save is None:
            raise ValueError("the recording needs a place to go: --web, --save or both")
        self.rec = rr.RecordingStream(APPLICATION_ID)
        self.address: str | None = None
        self._relay = None
        layout = blueprint(roots)
        sinks = []
        if web:
            # the relay lives with its own (empty) stream, so that the recording can also have a file sink
            self._relay = rr.RecordingStream(f"{APPLICATION_ID}_relay", send_properties=False)
            uri = rr.serve_relay(bind_ip=host, grpc_port=grpc_port or free_port(host), recording=self._relay,
                                 default_blueprint=layout)
            port = web_port or free_port(host)
            rr.serve_web_viewer(bind_ip=host, web_port=port, open_browser=False, connect_to=uri)
            self.address = f"http://{host}:{port}/?url={urllib.parse.quote(uri, safe='')}"
            sinks.append(rr.GrpcSink(uri))
        if save is not None:
            Path(save).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(save)))
        self.rec.set_sinks(*sinks, default_blueprint=layout)

    def close(self) -> None:
        """Flush what was logged (the file gets its footer); the web viewer stops with the process."""
        self.rec.flush()
        self.rec.disconnect()
