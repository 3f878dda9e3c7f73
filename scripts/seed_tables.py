"""Shared pieces of the accuracy scripts: run (case, seed) jobs in parallel and tabulate median (min-max)."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable


def run_jobs(fn: Callable[[str, int], dict], jobs: list[tuple[str, int]], n_jobs: int) -> list[dict]:
    """fn(case, seed) for every job, n_jobs at a time, results in job order."""
    with ThreadPoolExecutor(n_jobs) as pool:
        return list(pool.map(lambda cs: fn(*cs), jobs))


def summarise(runs: list[dict], keys: list[str]) -> dict[str, tuple[float, float, float] | None]:
    """key -> (median, min, max) over the runs that report it (None where none does)."""
    out = {}
    for k in keys:
        vals = [r[k] for r in runs if r.get(k) is not None]
        out[k] = (statistics.median(vals), min(vals), max(vals)) if vals else None
    return out


def tabulate(cases: list[str], results: list[dict], keys: list[str], n_cols: int,
             row: Callable[[str, dict], str]) -> tuple[list[str], dict]:
    """One markdown row per case from its successful runs (``row(case, stats)``), and the stats per case."""
    rows, table = [], {}
    for case in cases:
        ok = [r for r in results if r["case"] == case and "error" not in r]
        if not ok:
            rows.append(f"| {case} | failed |" + " |" * (n_cols - 2))
            continue
        stats = summarise(ok, keys)
        table[case] = {"median_min_max": stats, "seeds": [r["seed"] for r in ok]}
        rows.append(row(case, stats))
    return rows, table


def cell(stats: tuple[float, float, float] | None, digits: int = 2) -> str:
    """'median (min–max)' or '–'."""
    if stats is None:
        return "–"
    med, lo, hi = stats
    return f"{med:.{digits}f} ({lo:.{digits}f}–{hi:.{digits}f})"


def write_table(root: Path, stem: str, header: list[str], rows: list[str], seeds, payload: dict) -> str:
    """root/<stem>.md (the table) and root/<stem>.json (payload); returns the markdown."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *rows]
    md = "\n".join(lines) + f"\n\nMedian (min–max) over seeds {seeds}; runs in {shown_folder(root)}.\n"
    (root / f"{stem}.md").write_text(md)
    (root / f"{stem}.json").write_text(json.dumps(payload, indent=2))
    return md


def write_docs_page(path: Path, title: str, intro: str, table_md: str, command: str, wall_s: float) -> None:
    """A dated page for docs/: the table, with the command, commit and machine that produced it."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], capture_output=True, text=True).stdout.strip()

    commit = git("rev-parse", "--short", "HEAD") or "unknown"
    # docs/ (this page, its figure, the other pages) does not change a number: only code makes a run dirty
    dirty = " (with uncommitted changes)" if git("status", "--porcelain", "--untracked-files=no", "--", ".",
                                                ":(exclude)docs") else ""
    page = [f"# {title}", "", intro, "",
            f"Written by `{command}` on {time.strftime('%Y-%m-%d %H:%M')}, commit {commit}{dirty}, "
            f"{os.cpu_count()} CPU cores, {wall_s / 60:.1f} min wall.", "", table_md]
    path.write_text("\n".join(page))


def shown_folder(root) -> str:
    """A run folder as a page names it: relative to the working folder (the repository, for `make`), or,
    outside it, as a folder given by --out (a page names no path of the machine that wrote it)."""
    try:
        return str(Path(root).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return f"a folder outside the repository (--out {Path(root).name})"


def parse_script_args(ap, command: str, outputs: str, jobs: bool = True):
    """The options every table script shares (--jobs, --out, --docs, overrides after --), parsed.

    Returns (args, the output folder (made), the start time for the page's wall time).
    """
    from pathlib import Path as _Path

    if jobs:
        ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=_Path, default=None,
                    help="the output folder (default outputs/<table>/<timestamp>)")
    ap.add_argument("--docs", type=_Path, default=None, help="also write the table as a dated page there")
    ap.add_argument("overrides", nargs="*", help=f"extra otm {command} overrides, after --")
    a = ap.parse_args()
    root = a.out or _Path(outputs) / time.strftime("%Y-%m-%d_%H-%M-%S")
    root.mkdir(parents=True, exist_ok=True)
    return a, root, time.perf_counter()
