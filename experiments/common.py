"""What the experiment scripts share: running racer's commands as resumable runs, reading their CSVs, tables.

Each experiment is one command that runs several ``python -m racer.*`` jobs,
each in its own folder under the experiment's output folder. A job that
finished leaves ``done.json`` there and is skipped when the experiment runs
again, so an interrupted experiment resumes where it stopped; a racer.train run it stopped goes on from
its last checkpoint (or finished stage) with ``resume=``. Jobs run up to
``jobs`` at a time, each on its own port (TORCS instance). The result is a
table (``NAME.csv`` and ``NAME.md``, written atomically, headed by the command that made it) and a plot.
``--publish NAME`` also copies the Markdown tables to ``docs/results/NAME/``, which the documentation
includes: the docs' results tables are these files, never copied by hand.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import shlex
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from datetime import date
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from racer.atomic import versions, write_text  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: Where ``--publish NAME`` puts an experiment's tables for the documentation (``docs/results/NAME/``).
PUBLISHED = ROOT / "docs" / "results"


@dataclass(frozen=True)
class Job:
    """One ``python -m MODULE hydra.run.dir=FOLDER env.port=PORT overrides...`` run in ``FOLDER = out / name``
    (a MODULE ending in ``.py`` is a script of this folder, run by its path with the same arguments)."""

    out: Path
    name: str
    module: str
    overrides: tuple[str, ...] = ()

    @property
    def folder(self) -> Path:
        """The run's folder: its outputs, ``stdout.log`` and, once it finished, ``done.json``."""
        return self.out / self.name


def absolute(path: str | Path) -> Path:
    """``path`` as an absolute path (from the working directory): the jobs run from the checkout, so every folder
    they are given is absolute."""
    return Path(path).resolve()


def arguments(doc: str, name: str, port: int) -> argparse.ArgumentParser:
    """The options every experiment has: ``--parallel``, ``--port``, ``--out`` (``outputs/experiments/NAME``,
    made absolute)."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--parallel", type=int, default=2, help="runs at a time (each with its own TORCS instance)")
    parser.add_argument("--port", type=int, default=port, help="UDP port of the first run's TORCS")
    parser.add_argument("--out", type=absolute, default=absolute(Path("outputs/experiments") / name),
                        help="the experiment's folder")
    parser.add_argument("--publish", metavar="NAME", help="also copy the tables to docs/results/NAME/ (the docs include them)")
    return parser


def command_line() -> str:
    """This experiment's command as typed (``python experiments/NAME.py ARGS``)."""
    return shlex.join(["python", f"experiments/{Path(sys.argv[0]).name}", *sys.argv[1:]])


def publish(out: Path, name: str | None) -> None:
    """Copy the Markdown tables of ``out`` to ``docs/results/NAME/`` (nothing when ``name`` is None)."""
    if name is None:
        return
    if not name.replace("-", "").replace("_", "").isalnum():
        raise SystemExit(f"error: --publish {name!r}: give a folder name of letters, digits, - and _")
    for table in sorted(Path(out).glob("*.md")):
        write_text(PUBLISHED / name / table.name, table.read_text())
        print(f"published {PUBLISHED / name / table.name}")


def run_jobs(jobs: list[Job], port: int, parallel: int = 1, stride: int = 1) -> None:
    """Run the jobs not yet done (``parallel`` at a time, on ports ``port + k * stride`` for k below
    ``parallel``: a job that starts several TORCS instances, as ppo's ``collector.envs`` and its evaluation
    instance, takes ``stride`` consecutive ports).

    Output of each job goes to ``FOLDER/stdout.log``. A failed job stops the experiment with the end of
    its log and the command to rerun it: the jobs after it do not start, those running beside it (``parallel``)
    run to their end first. (racer.train
    and racer.evaluate run torch on one thread, ``threads=1``, so parallel jobs
    do not oversubscribe the cores their TORCS instances also need.)
    """
    done = finished(jobs)
    todo = [j for j in jobs if j not in done]
    if done:
        outs = ", ".join(sorted({str(j.out) for j in done}))
        print(f"{len(done)} of {len(jobs)} runs already done in {outs} (delete their folders to redo them)")
    free = list(range(port, port + parallel * stride, stride))

    failed = threading.Event()  # set by the first job that fails: the jobs after it do not start

    def run(job: Job) -> None:
        if failed.is_set():
            return
        p = free.pop()
        try:
            _run_one(job, p)
        except BaseException:
            failed.set()
            raise
        finally:
            free.append(p)

    with ThreadPoolExecutor(max_workers=parallel) as pool:
        for fut in [pool.submit(run, j) for j in todo]:
            fut.result()


def finished(jobs: list[Job]) -> list[Job]:
    """The jobs that finished (each left ``done.json`` in its folder)."""
    return [j for j in jobs if (j.folder / "done.json").is_file()]


def resumable(job: Job) -> bool:
    """Whether ``job`` is a racer.train run that stopped before it finished but after a checkpoint (ppo, sac)
    or a finished stage (bc, dagger): a rerun goes on from there (``resume=FOLDER``) instead of from step 0.
    Any complete version counts, as racer.train's resume falls back to an earlier one when the newest is damaged."""
    from racer.training.checkpoint import CHECKPOINT  # (torch: imported when a job runs, not with every experiment)
    from racer.training.imitation import STAGE

    return job.module == "racer.train" and any(versions(job.folder / d) for d in (CHECKPOINT, STAGE))


def logged_minutes(folder: Path) -> float:
    """The latest ``wall_s`` a run logged in its folder's CSVs (racer.train's rows carry it), in minutes; 0 without."""
    walls = [float(r["wall_s"]) for f in Path(folder).glob("*.csv") for r in read_csv(f) if r.get("wall_s")]
    return max(walls, default=0.0) / 60


def _run_one(job: Job, port: int) -> None:
    job.folder.mkdir(parents=True, exist_ok=True)
    target = [str(Path(__file__).with_name(job.module))] if job.module.endswith(".py") else ["-m", job.module]
    from racer.training.checkpoint import RESUME_OVERRIDES

    resume = resumable(job)
    # a resumed run keeps its config.yaml's settings; of the job's own, only those a resume may change go along
    overrides = [f"resume={job.folder}", *(o for o in job.overrides if o.startswith(RESUME_OVERRIDES))] if resume \
        else list(job.overrides)  # fmt: skip
    cmd = [sys.executable, *target, f"hydra.run.dir={job.folder}", f"env.port={port}", *overrides]
    print(f"[{job.name}] {'resumed' if resume else 'started'}: {' '.join(cmd[1:])}", flush=True)
    before = logged_minutes(job.folder) if resume else 0.0
    t0 = time.monotonic()
    with (job.folder / "stdout.log").open("a" if resume else "w") as log:  # a resume keeps the log before it
        rc = subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT).returncode
    if rc != 0:
        tail = (job.folder / "stdout.log").read_text()[-2000:]
        raise SystemExit(f"error: [{job.name}] failed (exit {rc}); its log ends:\n{tail}\nrerun: {' '.join(cmd)}")
    minutes = (time.monotonic() - t0) / 60
    done = {"command": cmd, "minutes": round(minutes, 2)}
    if resume:  # the minutes count the stopped part too, up to its last log row
        done.update(minutes=round(minutes + before, 2), resumed_after_minutes=round(before, 2))
    write_text(job.folder / "done.json", json.dumps(done))
    print(f"[{job.name}] done in {minutes:.1f} min", flush=True)


def read_csv(path: Path) -> list[dict]:
    """The rows of a CSV file; none when the file does not exist (e.g. a run without a finished episode)."""
    if not Path(path).is_file():
        return []
    with Path(path).open() as f:
        return list(csv.DictReader(f))


def read_table(path: Path) -> list[dict]:
    """The rows of a table :func:`write_table` wrote: its ``NAME.csv``, or its ``NAME.md`` (as ``--publish``
    copies it), as strings, an empty cell as ``""``. (The Markdown's floats carry 5 significant digits.)

    Raises:
        SystemExit: the file does not exist or holds no table.
    """
    path = Path(path)
    if not path.is_file():
        raise SystemExit(f"error: {path}: no such table; give a NAME.csv or NAME.md that an experiment wrote")
    if path.suffix == ".csv":
        rows = read_csv(path)
    else:
        lines = [ln.strip() for ln in path.read_text().splitlines() if ln.lstrip().startswith("|")]
        cells = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]
        rows = [dict(zip(cells[0], r)) for r in cells[2:]] if len(cells) > 2 else []  # (cells[1]: the --- row)
    if not rows:
        raise SystemExit(f"error: {path}: no table rows in it; give a NAME.csv or NAME.md that an experiment wrote")
    return rows


def number(value) -> float | None:
    """A CSV cell as a float, or None when it is empty (e.g. no lap)."""
    return float(value) if value not in ("", None) else None


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for one value); (nan, nan) for none."""
    if not values:
        return math.nan, math.nan
    m = sum(values) / len(values)
    var = sum((v - m) ** 2 for v in values) / (len(values) - 1) if len(values) > 1 else 0.0
    return m, math.sqrt(var)


def write_table(rows: list[dict], out: Path, name: str, title: str) -> str:
    """Write ``NAME.csv`` and ``NAME.md`` (a Markdown table under ``title``) atomically; returns the Markdown."""
    cols = list(rows[0])
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=cols)
    writer.writeheader()
    writer.writerows(rows)
    write_text(out / f"{name}.csv", buf.getvalue())

    def cell(v) -> str:
        if isinstance(v, float):
            return "" if math.isnan(v) else f"{v:.5g}"
        return "" if v is None else str(v)

    made = f"Written by `{command_line()}` on {date.today().isoformat()}."
    lines = [f"**{title}**", "", made, "", "| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    lines += ["| " + " | ".join(cell(r[c]) for c in cols) + " |" for r in rows]
    md = "\n".join(lines) + "\n"
    write_text(out / f"{name}.md", md)
    return md


def write_comparison(results: dict[str, list[float]], out: Path, name: str, title: str, metric: str) -> str:
    """Write ``NAME.csv|md``: :func:`racer.stats.compare` of ``{method: per-seed results}`` (the first method
    is the baseline; methods without results are left out, methods with one value get no tests). Returns the
    Markdown, or a line saying there was nothing to compare."""
    from racer import stats

    have = {k: v for k, v in results.items() if v}
    if not have:
        return f"# {title}\n\nno method has a result to compare\n"
    return write_table(stats.compare(have, metric=metric).rows, out, name, title)


def save_plot(fig, path: Path) -> None:
    """Save a matplotlib figure atomically (temporary file in the same folder, then rename)."""
    from racer.atomic import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight", format=path.suffix.lstrip("."))
