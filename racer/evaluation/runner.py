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
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import step_mdp

from racer.envs import EndReason, TorcsEnv, TorcsEnvConfig
from racer.envs.reward import reward_terms
from racer.evaluation.report import corner_table, find_corners, plot_lap
from racer.atomic import write_json, write_text
from racer.evaluation.telemetry import TelemetryRecorder, read_rows, write_rows
from racer.envs.torcs import protocol
from racer.keys import END_REASON, LAP_TIME, SCR, STALE_TICKS
from racer.transforms import TransformsConfig, apply_aids, build_transforms

Policy = Callable[[TensorDictBase], TensorDictBase]


def run_laps(
    policy: Policy,
    env_config: TorcsEnvConfig,
    transforms: TransformsConfig,
    out_dir: Path,
    laps: int = 1,
    max_ticks: int = 12_000,
    telemetry_format: str = "parquet",
    plots: bool = True,
    reference: Path | None = None,
    label: str = "policy",
    echo: Callable[[str], None] = print,
) -> dict:
    """Drive ``laps`` laps from a standing start and write the run's files; returns the summary."""
    if telemetry_format not in ("parquet", "csv"):
        raise ValueError(f"telemetry format {telemetry_format!r}: use 'parquet' or 'csv'")
    out_dir = Path(out_dir)
    env = TransformedEnv(TorcsEnv(env_config), build_transforms(transforms))
    env.transform.eval()  # deterministic: no previous-steer noise
    recorder = TelemetryRecorder()
    stale = 0
    # Python's cyclic collector would pause the loop for tens of ms as telemetry grows;
    # under the 10 ms league timeout such a pause is a stale tick, and the lap time
    # would depend on it. Collect after the laps instead.
    gc.disable()
    try:
        td = env.reset()
        prev = {name: td[SCR, name].tolist() for name in protocol.SENSOR_FIELDS}
        prev_steer = 0.0
        while True:
            td = policy(td)
            command = {k: v.item() for k, v in apply_aids(td["action"], td[SCR], transforms.aids).items()}
            td = env.step(td)
            nxt = td["next"]
            cur = {name: nxt[SCR, name].tolist() for name in protocol.SENSOR_FIELDS}
            lap_time = nxt[LAP_TIME].item()
            terms = reward_terms(cur, prev, command["steer"], prev_steer, lap_time or None)
            recorder.add(cur, td["action"].clamp(-1, 1).tolist(), command, terms, nxt["reward"].item(), lap_time)
            stale += nxt[STALE_TICKS].item()
            if lap_time > 0:
                echo(f"lap {len(recorder.lap_ends)}: {lap_time:.3f} s")
            reason = EndReason(nxt[END_REASON].item())
            if reason != EndReason.NONE or len(recorder.lap_ends) >= laps or len(recorder.rows) >= max_ticks:
                break
            prev, prev_steer = cur, command["steer"]
            td = step_mdp(td)
    finally:
        gc.enable()
        env.close()
    if stale:
        echo(
            f"note: the server simulated {stale} tick(s) on a stale command (reply timeout "
            f"{env_config.timeout_us} us); lap times can differ slightly from run to run. "
            "env.timeout_us=0 (synchronous) reproduces them exactly."
        )
    return _write(recorder, out_dir, laps, reason, stale, env_config, transforms, telemetry_format, plots, reference, label)


def _write(recorder, out_dir, laps, reason, stale, env_config, transforms, fmt, plots, reference, label) -> dict:
    done = recorder.laps()
    telemetry = write_rows(out_dir / f"telemetry.{fmt}", recorder.rows)
    first = recorder.lap_rows(done[0]) if done else recorder.rows
    ref_rows = read_rows(reference) if reference else None
    corners = find_corners(first, ref_rows)
    table = corner_table(corners)
    write_text(out_dir / "corners.txt", table + "\n")
    pictures = plot_lap(first, out_dir, label) if plots else []
    if len(done) >= laps:
        outcome = "complete"
    elif reason == EndReason.NONE:
        outcome = "tick limit"
    else:
        outcome = f"failed: {reason.name}"
    summary = {
        "policy": label,
        "outcome": outcome,
        "end_reason": reason.name,
        "laps": [asdict(lap) for lap in done],
        "ticks": len(recorder.rows),
        "stale_ticks": stale,
        "race": asdict(env_config.race),
        "timeout_us": env_config.timeout_us,
        "aids": transforms.aids.to_dict(),
        "telemetry": str(telemetry.name),
        "plots": [p.name for p in pictures],
        "corners": [asdict(c) for c in corners],
        "reference": str(reference) if reference else None,
    }
    write_json(out_dir / "summary.json", summary)
    return summary
