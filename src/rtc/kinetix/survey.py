"""``rtc kinetix survey``: where PPO stands on every level, from the cache (finished or not).

Per level: updates and environment steps so far, the best and the latest training solve rate,
whether the run is finished (stopped early, or at the preset's step budget) and, for a shipped
expert, its mean-action solve rate under the execution noise. Unfinished runs get their learning
curve drawn from the checkpoint, so a run cut off by a session's end still shows how it went.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from flax import serialization

from rtc.kinetix import shipped
from rtc.kinetix.curves import write_learning_curve
from rtc.kinetix.levels import LEVELS
from rtc.kinetix.pipeline import KinetixPreset, cache_folder
from rtc.kinetix.ppo import ExpertResult


def _best(history: np.ndarray) -> float:
    return float(np.nanmax(history)) if np.isfinite(history).any() else 0.0


def survey_rows(preset: KinetixPreset, out_dir: Path, shipped_dir: Path = shipped.SHIPPED_DIR) -> list[dict[str, Any]]:
    per_update = preset.ppo.num_envs * preset.ppo.rollout_steps
    rows = []
    for level in LEVELS:
        folder, fingerprint = cache_folder(level, preset, out_dir)
        row: dict[str, Any] = {"level": level, "state": "not tried", "updates": 0, "best": None, "last": None}
        meta_path, checkpoint = folder / "experts.json", folder / "ppo-checkpoint.msgpack"
        if meta_path.exists():
            meta = json.loads(meta_path.read_text())
            history = np.asarray(meta["history"], dtype=float)
            history[history < 0] = np.nan
            state = "stopped early" if meta["stopped_early"] else "full budget"
            row |= {"state": state, "updates": meta["updates"], "best": max(meta["best_solve_rate"])}
            row["last"] = float(np.nan_to_num(history[-1]).max()) if len(history) else None
        elif checkpoint.exists():
            raw = serialization.msgpack_restore(checkpoint.read_bytes())
            history = np.asarray(raw["history"], dtype=float).reshape(-1, preset.ppo.seeds)
            returns = np.asarray(raw["returns"], dtype=float).reshape(-1, preset.ppo.seeds)
            row |= {"state": "in progress", "updates": len(history), "best": _best(history)}
            row["last"] = float(np.nan_to_num(history[-1]).max()) if len(history) else None
            result = ExpertResult(None, np.zeros(preset.ppo.seeds), history, returns)
            title = f"PPO on {level} ({preset.name} preset), in progress"
            row["curve"] = str(write_learning_curve(result, preset.ppo, folder, title)[1])
        known = shipped.shipped_meta(level, shipped_dir)
        if known is not None and known.get("trained_as") == fingerprint:
            row["mean_action"] = known["mean_action_solve_rate"]["float16"]
            row["state"] = "shipped"
            row |= {"updates": known["updates"], "best": max(known["best_solve_rate"])}
        row["env_steps"] = row["updates"] * per_update
        rows.append(row)
    return rows


def format_survey(rows: list[dict[str, Any]]) -> str:
    def num(x: Any) -> str:
        return "-" if x is None else f"{x:.3f}"

    lines = [
        "| level | state | PPO updates | env steps | best training solve rate | latest | mean-action solve rate |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['level']} | {r['state']} | {r['updates']} | {r['env_steps']:,} | {num(r['best'])} | "
            f"{num(r['last'])} | {num(r.get('mean_action'))} |"
        )
    return "\n".join(lines)
