"""`dyna view`: play a dynamized avatar's per-frame Gaussians in the browser."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console


def view(
    path: Annotated[Path, typer.Argument(help="A `dyna dynamize` output folder (ply/<method>/) "
                                         "or a `dyna render-ggd` export (ply/).")],
    port: Annotated[int, typer.Option(min=0, max=65535, help="Port on 127.0.0.1 (0: any free).")] = 8000,
    static_html: Annotated[Path | None, typer.Option(
        help="Write one self-contained HTML file (data embedded) instead of serving.")] = None,
) -> None:
    """Orbit a dynamic Gaussian avatar while it plays (served on 127.0.0.1 only, to local
    Host names: 127.0.0.1, localhost, [::1]).

    PATH is only read: its sequences are converted to streams cached in
    $AVATARDYN_CACHE/viewer/ (default ~/.cache/avatardyn/viewer/), which can be deleted.
    For display, each Gaussian's scales along the surface are raised to at least 0.55 × the
    spacing of its neighbours, so the surface shows closed however close you zoom.

    Example:  dyna view demo_out/dynamize --port 8000   (or: dyna view demo_out/dynamize --static-html avatar.html)
    """
    from avatardyn_models.viewer import make_server, prepare_site, write_static_html

    console = Console()
    site = prepare_site(path)
    names = ", ".join(s["name"] for s in site.config["sequences"])
    if static_html is not None:
        out = write_static_html(site, static_html)
        console.print(f"view: {names} → {out} ({out.stat().st_size / 1e6:.1f} MB)")
        return
    server = make_server(site, port)
    console.print(f"view: {names} at http://127.0.0.1:{server.server_address[1]}/  (Ctrl-C stops)")
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        console.print("view: stopped")
    finally:
        server.server_close()


def register(app: typer.Typer) -> None:
    app.command("view")(view)
