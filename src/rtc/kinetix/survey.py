"""``rtc kinetix survey``: where PPO stands on every level, from the cache (finished or not).

Per level: updates and environment steps so far, the best and the latest training solve rate,
whether the run is finished (stopped early, or at the preset's step budget) and, for a shipped
expert, its mean-action solve rate under the execution noise. Unfinished runs get their learning
curve drawn from the checkpoint, so a run cut off by a session's end still shows how it went.

With ``outcomes`` episodes (``--outcomes N``), each level also gets *how* its episodes end
(``rtc.kinetix.outcomes``): solved / died / timed out and the share of the way to the goal, for
random actions and for PPO's policy (the shipped expert, else the best survivor, else the run's
latest parameters), all in one compilation of the engine.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from rtc.kinetix import shipped
from rtc.kinetix.curves import write_learning_curve
from rtc.kinetix.env import KinetixTask, load_level
from rtc.kinetix.levels import LEVELS, level_path
from rtc.kinetix.outcomes import EpisodeOutcomes
from rtc.kinetix.ppo import ExpertResult, init_params
from rtc.kinetix.ppo_experts import CHECKPOINT, FINAL, cache_folder, stacked_template
from rtc.kinetix.presets import KinetixPreset


def _best(history: np.ndarray) -> float:
    return float(np.nanmax(history)) if np.isfinite(history).any() else 0.0


def survey_rows(preset: KinetixPreset, out_dir: Path, shipped_dir: Path = shipped.SHIPPED_DIR) -> list[dict[str, Any]]:
    per_update = preset.ppo.num_envs * preset.ppo.rollout_steps
    rows = []
    for level in LEVELS:
        folder = cache_folder(level, preset, out_dir)[0]
        row: dict[str, Any] = {"level": level, "state": "not tried", "updates": 0, "best": None, "last": None}
        meta_path, checkpoint = folder / "experts.json", folder / CHECKPOINT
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
        known = shipped.shipped_for(level, preset.ppo, shipped_dir, preset.data)
        if known is not None:
            row["mean_action"] = known["mean_action_solve_rate"]["float16"]
            row["state"] = "shipped"
            row |= {"updates": known["updates"], "best": max(known["best_solve_rate"])}
        row["env_steps"] = row["updates"] * per_update
        rows.append(row)
    return rows


def policy_to_probe(
    level: str,
    preset: KinetixPreset,
    out_dir: Path,
    task: KinetixTask,
    levels_dir: Any,
    shipped_dir: Path = shipped.SHIPPED_DIR,
) -> tuple[str, dict[str, Any]] | None:
    """``(which, one seed's actor params)`` to run on ``level``: the shipped expert, else the best
    surviving seed, else the latest parameters of the run (finished or not) of the seed with the
    best latest training solve rate; ``None`` if PPO never ran there. ``task``: any level's, for
    the parameter shapes."""
    folder = cache_folder(level, preset, out_dir)[0]
    if shipped.shipped_for(level, preset.ppo, shipped_dir, preset.data) is not None:
        params = shipped.load_expert(level, level_path(level, levels_dir), shipped_dir, preset.data)[0]
        return "shipped", _seed(params, 0)
    if (folder / "experts.msgpack").exists():
        survivors = json.loads((folder / "experts.json").read_text())["survivors"]
        template = stacked_template(task, preset, len(survivors))
        return "best", _seed(serialization.from_bytes(template, (folder / "experts.msgpack").read_bytes()), 0)
    for name in (CHECKPOINT, FINAL):
        if (folder / name).exists():
            raw = serialization.msgpack_restore((folder / name).read_bytes())
            template = stacked_template(task, preset, preset.ppo.seeds)
            history = np.asarray(raw["history"], dtype=float).reshape(-1, preset.ppo.seeds)
            seed = int(np.argmax(np.nan_to_num(history[-1], nan=-1.0))) if len(history) else 0
            return "latest", _seed(serialization.from_state_dict(template, raw["params"]), seed)
    return None


def _seed(stacked: Any, seed: int) -> Any:
    return jax.tree.map(lambda p: jnp.asarray(p[seed], jnp.float32), stacked)


def add_outcomes(
    rows: list[dict[str, Any]],
    preset: KinetixPreset,
    out_dir: Path,
    levels_dir: Any,
    episodes: int,
    shipped_dir: Path = shipped.SHIPPED_DIR,
    progress: bool = True,
) -> None:
    """Put ``random`` and ``policy`` (``EpisodeOutcomes`` over ``episodes`` first episodes) and
    ``policy_of`` into each survey row (``survey_rows``'s)."""
    from tqdm.auto import tqdm

    from rtc.kinetix.outcomes import OutcomeProbe

    task = KinetixTask(LEVELS[0], levels_dir)
    probe = OutcomeProbe(task, episodes)
    zero = probe.zero_actor(init_params(jax.random.key(0), task.feature_dim, task.action_dim, preset.ppo.width))
    key = jax.random.key(preset.ppo.seed)
    for row in tqdm(rows, desc="episode outcomes", disable=not progress):
        start = load_level(row["level"], levels_dir)
        row["random"] = probe(start, zero, key, scale=1.0)
        found = policy_to_probe(row["level"], preset, out_dir, task, levels_dir, shipped_dir)
        if found is not None:
            row["policy_of"], actor = found
            row["policy"] = probe(start, actor, key)


def _outcome_cell(o: EpisodeOutcomes | None) -> str:
    if o is None:
        return "-"
    return f"{o.solved:.2f} / {o.died:.2f} / {o.timed_out:.2f}, {o.approach:+.0%}"


def format_survey(rows: list[dict[str, Any]]) -> str:
    """The README's survey table; with outcome columns (solved / died / timed out, share of the
    way to the goal) when ``add_outcomes`` filled them in."""

    def num(x: Any) -> str:
        return "-" if x is None else f"{x:.3f}"

    outcomes = any("random" in r for r in rows)
    head = "| level | state | PPO updates | env steps | best training solve rate | latest | mean-action solve rate |"
    if outcomes:
        head += " random actions: solved / died / timed out, approach | PPO policy (which): same |"
    lines = [head, "|" + " --- |" * head.count(" | ") + " --- |"]
    for r in rows:
        line = (
            f"| {r['level']} | {r['state']} | {r['updates']} | {r['env_steps']:,} | {num(r['best'])} | "
            f"{num(r['last'])} | {num(r.get('mean_action'))} |"
        )
        if outcomes:
            which = f" ({r['policy_of']})" if "policy_of" in r else ""
            line += f" {_outcome_cell(r.get('random'))} | {_outcome_cell(r.get('policy'))}{which} |"
        lines.append(line)
    return "\n".join(lines)
