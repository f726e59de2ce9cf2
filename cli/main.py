"""Entry point of the `dyna` command line.

Each command lives in its own module under `cli/` and exposes `register(app)`.

Exit codes (also in `dyna --help` and the README):
  0    everything was done;
  1    some units failed (each listed with its reason; re-run to retry them), or an internal
       error: one "internal error:" line, the traceback in a log file it names;
  2    bad input: one "error: ..." line naming the file, the value and the fix;
  130  interrupted (Ctrl-C): finished units are kept, a re-run resumes.
DYNA_TRACEBACK=1 re-raises internal errors with their traceback, for developers.
"""

from __future__ import annotations

import datetime
import importlib
import os
import sys
import traceback
from pathlib import Path

import typer
from rich.console import Console
from rich.text import Text

from dynahuman_tools.errors import DynaError

EXIT_CODES = {0: "done", 1: "units failed (listed) or internal error (traceback in a log file)",
              2: "bad input", 130: "interrupted (finished units are kept)"}
INTERRUPTED = 130
TRACEBACK_ENV = "DYNA_TRACEBACK"

app = typer.Typer(
    name="dyna",
    help="AvatarDynamizer: dynamic human avatars from multi-view capture.\n\n"
    "Pipeline: ingest → reconstruct → markers → track → deform → embed-textures → "
    "train ggd|dtg → dynamize.\n\n"
    "Exit codes: " + "; ".join(f"{code} {meaning}" for code, meaning in EXIT_CODES.items()) + ". "
    f"{TRACEBACK_ENV}=1 shows the traceback of an internal error.",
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
    """Run the app and exit with the codes of the module docstring."""
    sys.exit(run_app())


def run_app() -> int:
    """The app's exit code. In non-standalone mode typer returns the code of a command's
    `typer.Exit(1)`, and of the `Exit(130)` it turns a KeyboardInterrupt into, instead of
    exiting; usage errors (`typer.BadParameter`, its vendored click's) it raises."""
    try:
        code = app(standalone_mode=False)
    except DynaError as e:
        _print_error(Text("error: ", style="bold red") + Text(str(e)))
        return e.exit_code
    except typer.TyperException as e:  # usage errors (typer's own click): shown, exit 2
        e.show()
        return e.exit_code
    except typer.Abort:  # end of input at a prompt
        _print_error(Text("aborted"))
        return 1
    except KeyboardInterrupt:  # one arriving outside the command, e.g. while typer builds it
        code = INTERRUPTED
    except Exception as e:
        if os.environ.get(TRACEBACK_ENV, "") not in ("", "0"):
            raise
        return _report_internal_error(e)
    if code == INTERRUPTED:
        _print_error(Text("interrupted; finished units are kept, re-run to resume"))
    return code if isinstance(code, int) else 0


def _print_error(message: Text) -> None:
    # The message is plain text: no rich markup or :emoji: codes inside it.
    Console(stderr=True).print(message, highlight=False, soft_wrap=True)


def _report_internal_error(error: Exception) -> int:
    """One line naming the error and the log file that holds its traceback; exit code 1
    (like a failed unit: the toolkit, not the input, is at fault, and a re-run may help)."""
    details = "".join(traceback.format_exception(error))
    log = _write_error_log(details)
    where = f"details in {log}" if log is not None else f"set {TRACEBACK_ENV}=1 to see the traceback"
    message = " ".join(str(error).split())  # one line, even for a multi-line message
    summary = f"{type(error).__name__}: {message}" if message else type(error).__name__
    _print_error(Text("internal error: ", style="bold red") + Text(f"{summary} ({where})"))
    return 1


def _error_log_dir() -> Path:
    """Folder of the tracebacks of internal errors, beside the toolkit's other caches."""
    return Path.home() / ".cache" / "avatardyn" / "logs"


def _write_error_log(details: str) -> Path | None:
    """Write the command line and `details` to a new log file; None if that fails too."""
    from dynahuman_tools import __version__
    from dynahuman_tools.io import write_text

    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    path = _error_log_dir() / f"dyna-{stamp}-{os.getpid()}.log"
    try:
        write_text(path, f"dyna {' '.join(sys.argv[1:])}\ntoolkit {__version__}, "
                         f"python {sys.version.split()[0]}\n\n{details}")
    except OSError:
        return None
    return path


if __name__ == "__main__":
    main()
