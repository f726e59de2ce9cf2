"""Browser viewer of dynamic Gaussian avatars (`dyna view`): the compact `.dstream`
sequence format (`stream`) and the local server / static-HTML writer (`server`)."""

from .server import Site, make_server, prepare_site, write_static_html
from .stream import Frames, convert, read_frames, read_stream, write_stream

__all__ = ["Frames", "Site", "convert", "make_server", "prepare_site", "read_frames",
           "read_stream", "write_static_html", "write_stream"]
