"""Standing-start laps of one policy under given conditions, with telemetry, plots and a summary.

:func:`run_laps` drives the policy through the configured transform stack
(the driving aids built from the one :class:`racer.transforms.AidsConfig`),
records every tick, and writes into ``out_dir``:

    summary.json     laps (time, top speed, damage, time off track), end reason,
                     conditions, stale ticks, corner table
    telemetry.parquet (or .csv)  one row per tick (see ``telemetry``)
    speed.png, line.png          of the first lap (or of the failed attempt)
    corners.txt                  the per-corner table

Nothing half-written is left: each file is written to a temporary name and
renamed. A failed lap (off track, stuck, ...) keeps its telemetry and the reason.
"""

from __future__ import annotations

import gc
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from tensordict import TensorDictBase

from racer.atomic import write_json, write_text
from racer.envs import TorcsEnvConfig
from racer.laps import LapResult, Step, drive, env_steps
from racer.evaluation.report import corner_table, find_corners, plot_lap, plot_map
from racer.evaluation.telemetry import TelemetryRecorder, check_format, read_rows, write_rows
from racer.task import make_env
from racer.transforms import TransformsConfig
from racer.transforms.command import command_success, describe_success, find_command_transform

Policy = Callable[[TensorDictBase], TensorDictBase]


def run_laps(
    policy: Policy,
    env_config: TorcsEnvConfig,
    transforms: TransformsConfig,
    out_dir: Path,
    laps: int = 1,
    telemetry_format: str = "parquet",
    plots: bool = True,
    reference: Path | None = None,
    label: str = "policy",
    echo: Callable[[str], None] = print,
    track=None,
    extra: dict | None = None,
) -> dict:
    """Drive ``laps`` laps from a standing start and write the run's files; returns the summary.

    The attempt ends at its laps or at the env's end predicates (``env_config.termination``,
    whose ``max_ticks`` is the tick limit). With ``track`` (a :class:`racer.track.TrackModel`) the lap is also
    drawn on the track map (``map.png``) and a track preview reads it; ``extra`` entries are added to the
    summary. With ``transforms.commands`` the summary's ``commands`` holds each high-level command's success
    (:func:`racer.transforms.command.command_success`)."""
    check_format(telemetry_format)
    env = make_env(env_config, transforms, track=track)
    env.transform.eval()  # deterministic: no previous-steer noise
    recorder = TelemetryRecorder()

    def on_tick(step: Step) -> None:
        recorder(step)
        if step.lap_time > 0:
            echo(f"lap {len(recorder.lap_ends)}: {step.lap_time:.3f} s")

    # Python's cyclic collector would pause the loop for tens of ms as telemetry grows;
    # under the 10 ms league timeout such a pause is a stale tick, and the lap time
    # would depend on it. Collect after the laps instead.
    gc.disable()
    try:
        result = drive(env_steps(env, policy), laps, on_tick=on_tick)
        track_length = env.base_env.track_length
        commanded = find_command_transform(env)
        commands = command_success(commanded.scores(), commanded.names) if commanded is not None else None
    finally:
        gc.enable()
        env.close()
    if result.stale_ticks:
        echo(_stale_note(result.stale_ticks, env_config.timeout_us))
    summary = _write(recorder, result, Path(out_dir), env_config, transforms, track_length, telemetry_format, plots,
                     reference, label, track)  # fmt: skip
    if commands is not None:
        echo(f"commands: {describe_success(commands)}")
    extra = {**(extra or {}), **({"commands": commands} if commands is not None else {})}
    if extra:
        summary.update(extra)
        write_json(Path(out_dir) / "summary.json", summary)
    return summary


def _stale_note(stale: int, timeout_us: int) -> str:
    """What the stale ticks say about the server: under a reply timeout they are expected; with
    ``timeout_us=0`` the server did not wait for replies, whatever was asked of it."""
    if timeout_us:
        return (
            f"note: the server simulated {stale} tick(s) on a stale command (reply timeout {timeout_us} us); "
            "lap times can differ slightly from run to run. env.timeout_us=0 (synchronous) reproduces them exactly."
        )
    return (
        f"note: the server simulated {stale} tick(s) on a stale command although env.timeout_us=0 asked it to "
        "wait for every reply: it did not run synchronously (a server without that mode?), so lap times can "
        "differ from run to run."
    )


def _write(recorder, result: LapResult, out_dir, env_config, transforms, track_length, fmt, plots, reference, label,
           track) -> dict:  # fmt: skip
    done = recorder.laps()
    telemetry = write_rows(out_dir / f"telemetry.{fmt}", recorder.rows)
    first = recorder.lap_rows(done[0]) if done else recorder.rows
    ref_rows = read_rows(reference) if reference else None
    corners = find_corners(first, ref_rows, model=track)
    write_text(out_dir / "corners.txt", corner_table(corners) + "\n")
    pictures = plot_lap(first, out_dir, label) if plots else []
    if plots and track is not None:
        pictures.append(plot_map(first, track, out_dir, label, ref_rows))
    summary = {
        "policy": label,
        "outcome": result.outcome,
        "end_reason": result.end_reason.name,
        "laps": [asdict(lap) for lap in done],
        "ticks": result.ticks,
        "distance": result.distance,
        "top_speed": result.top_speed,
        "stale_ticks": result.stale_ticks,
        "race": asdict(env_config.race),
        "track_length": track_length,
        "timeout_us": env_config.timeout_us,
        "aids": transforms.aids.to_dict(),
        "observation": transforms.observation.to_dict(),
        "telemetry": str(telemetry.name),
        "plots": [p.name for p in pictures],
        "corners": [asdict(c) for c in corners],
        "reference": str(reference) if reference else None,
    }
    write_json(out_dir / "summary.json", summary)
    return summary
