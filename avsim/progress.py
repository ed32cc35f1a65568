"""avsim's progress bars: one rich layout for every long job (generate, export, ingest, fit, training)."""

from __future__ import annotations


def rich_bar(unit: str, info: bool = False):
    """A ``rich.progress.Progress`` showing each task's description, its bar, done/total in ``unit``
    ("simulated s", "batches", …), the elapsed time and the time remaining; with ``info`` also the task's
    ``info`` field (e.g. the last loss), which every task must then set. A task's total must be a number
    (0 until it is known)."""
    from rich import progress as rp

    columns = [rp.TextColumn("{task.description}"), rp.BarColumn(),
               rp.TextColumn("{task.completed:.0f}/{task.total:.0f}" + (f" {unit}" if unit else ""))]
    if info:
        columns.append(rp.TextColumn("{task.fields[info]}"))
    return rp.Progress(*columns, rp.TimeElapsedColumn(), rp.TimeRemainingColumn())
