"""Entry point of the `dyna` command line.

Each command lives in its own module under `cli/` and exposes `register(app)`.
User-facing errors (`DynaError`) are printed as one line and exit with status 2.
"""

from __future__ import annotations

import importlib
import sys

import typer
from rich.console import Console
from rich.text import Text

from dynahuman_tools.errors import DynaError

app = typer.Typer(
    name="dyna",
    help="AvatarDynamizer: dynamic human avatars from multi-view capture.\n\n"
    "Pipeline: ingest → reconstruct → markers → track → deform → embed-textures → "
    "train ggd|dtg → dynamize.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Order here is the order `dyna --help` lists the commands: the pipeline order.
COMMAND_MODULES = [
    "cli.synth",
    "cli.ingest",
    "cli.info",
    "cli.reconstruct",
    "cli.markers",
    "cli.track",
    "cli.deform",
    "cli.export_mesh",
    "cli.embed_textures",
    "cli.run",
    "cli.train",
    "cli.train_dtg",
    "cli.sample_dtg",
    "cli.render_ggd",
    "cli.dynamize",
    "cli.eval",
    "cli.view",
    "cli.demo",
]

for _module in COMMAND_MODULES:
    importlib.import_module(_module).register(app)


def main() -> None:
    """Run the app, turning toolkit errors into one readable line and exit code 2."""
    try:
        app(standalone_mode=False)
    except DynaError as e:
        # The message is plain text: no rich markup or :emoji: codes inside it.
        message = Text("error: ", style="bold red") + Text(str(e))
        Console(stderr=True).print(message, highlight=False, soft_wrap=True)
        sys.exit(2)
    except (typer.Exit, SystemExit) as e:
        sys.exit(getattr(e, "exit_code", getattr(e, "code", 0)))
    except KeyboardInterrupt:
        Console(stderr=True).print("interrupted; finished units are kept, re-run to resume")
        sys.exit(130)
    except Exception as e:  # click usage errors arrive here in non-standalone mode
        import click

        if isinstance(e, click.exceptions.ClickException):
            e.show()
            sys.exit(e.exit_code)
        if isinstance(e, click.exceptions.Abort):
            sys.exit(1)
        raise


if __name__ == "__main__":
    main()
