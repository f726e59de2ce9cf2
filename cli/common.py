"""Parsing and reporting shared by the `dyna` commands."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import typer
from rich.console import Console
from rich.markup import escape


def parse_frames(spec: str | None, available: list[int]) -> list[int] | None:
    """`None` → all; `a:b[:s]` → the available frames in that range; `3,7,9` → those frames.

    Raises a usage error naming frames that the dataset does not have.
    """
    if spec is None:
        return None
    if ":" in spec:
        parts = [int(p) if p else None for p in spec.split(":")]
        start, stop, step = (parts + [None, None])[:3]
        chosen = [f for f in available if (start is None or f >= start) and (stop is None or f < stop)]
        return chosen[:: step or 1]
    wanted = [int(p) for p in spec.split(",") if p.strip()]
    missing = sorted(set(wanted) - set(available))
    if missing:
        raise typer.BadParameter(f"frames {missing} are not in the dataset ({available[0]}..{available[-1]})")
    return wanted


def report_stage(console: Console, name: str, report) -> None:
    """One line per stage run; failed units listed with their reasons; exit 1 if any failed."""
    console.print(
        f"{name}: {report.done} done, {report.skipped} already finished, "
        f"{len(report.failed)} failed in {report.seconds:.1f} s"
    )
    for unit, reason in sorted(report.failed.items()):
        console.print(f"  [red]{escape(unit)}[/]: {escape(reason)}", emoji=False)
    if report.failed:
        raise typer.Exit(1)


FORCE_HELP = "Compute every unit again, even those already finished."
WAIT_HELP = "If another process is running this stage on the dataset, wait for it instead of failing."
EXECUTOR_HELP = "Where units run: local (process pool of --workers) or ray (a Ray cluster)."
BODY_MODEL_PATH_HELP = ("SMPL-X model file (default: the one tracked with, if .npz; a .pkl must be "
                        "given here).")
ADDRESS_HELP = "Ray cluster address for --executor ray, e.g. auto or ray://head:10001 (default: a local cluster of --workers CPUs)."


@contextlib.contextmanager
def cli_executor(executor: str, address: str | None, workers: int) -> Iterator[object | None]:
    """`None` for `local` (the stage runs its own pool of `workers`), else a Ray executor,
    closed on exit. The dataset must be on storage every Ray node mounts at the same path."""
    from dynahuman_tools.run.executor import make_executor

    if executor not in ("local", "ray"):
        raise typer.BadParameter(f"--executor {executor!r}: choose local or ray")
    if executor == "local":
        if address is not None:
            raise typer.BadParameter("--address needs --executor ray")
        yield None
        return
    try:
        chosen = make_executor("ray", workers=workers, address=address)
    except ImportError:
        raise typer.BadParameter("--executor ray needs Ray: pip install 'avatardynamizer[ray]'") from None
    try:
        yield chosen
    finally:
        chosen.close()
