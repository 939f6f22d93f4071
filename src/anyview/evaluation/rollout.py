"""Evaluation episodes: which seed, camera and placement each one uses, and the rollout loop.

Protocols (SPEC §8):
  * ``free-view`` (paper Table 2): episode i is seed ``seed + i``: its own viewpoint from the
    view space and its own object placement.
  * ``multi-view`` (paper Table 12): a fixed set of ``n_views`` viewpoints (the cameras of
    seeds ``seed .. seed + n_views - 1``), episode i seen from viewpoint ``i % n_views``, with
    the objects placed within the central ``task.stable_spread`` of their ranges.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from anyview import geometry as geo

PROTOCOLS = ("free-view", "multi-view")


@dataclass(frozen=True)
class EpisodeSpec:
    episode: int
    seed: int
    view: int | None = None  # multi-view: index of the fixed viewpoint; free-view: None
    object_spread: float = 1.0


def episode_specs(protocol: str, n: int, seed: int, n_views: int = 5, stable_spread: float = 0.3) -> list[EpisodeSpec]:
    if protocol == "free-view":
        return [EpisodeSpec(i, seed + i) for i in range(n)]
    if protocol == "multi-view":
        return [EpisodeSpec(i, seed + i, view=i % n_views, object_spread=stable_spread) for i in range(n)]
    from anyview.errors import UnknownNameError

    raise UnknownNameError("protocol", protocol, PROTOCOLS)


def fixed_views(env, seed: int, n_views: int) -> list:
    """The multi-view protocol's cameras: those the view space draws for seeds seed.. ."""
    cams = []
    for k in range(n_views):
        env.reset(seed + k)
        cams.append(env.camera)
    return cams


def run_episode(env, agent, spec: EpisodeSpec, camera=None, record: bool = False) -> dict:
    """One closed-loop episode. Returns its row of ``eval_info.json`` and, with ``record``,
    the frames with the plan the agent was following at each step (for the videos)."""
    obs, info = env.reset(spec.seed, camera=camera, object_spread=spec.object_spread)
    agent.reset(spec.seed, env)
    frames: list[dict] = []
    done, steps = False, 0
    info = {"success": False, "failure": False}
    reached: dict[str, bool] = {}  # each subgoal: held at any step of the episode
    while not done:
        action = agent.act(obs)
        if record:
            frames.append({
                "rgb": obs["rgb"], "state": obs["state"], "plan": None if agent.plan is None else agent.plan.copy(),
                "extrinsics": obs["extrinsics"], "intrinsics": obs["intrinsics"],
            })  # fmt: skip
        obs, _, term, trunc, info = env.step(action)
        for name, held in info.get("subgoals", {}).items():
            reached[name] = reached.get(name, False) or bool(held)
        steps += 1
        done = term or trunc
    if record:
        frames.append({"rgb": obs["rgb"], "state": obs["state"], "plan": None,
                       "extrinsics": obs["extrinsics"], "intrinsics": obs["intrinsics"]})  # fmt: skip
    row = {**asdict(spec), "success": bool(info["success"]), "failure": bool(info["failure"]), "steps": steps,
           "final_state": [round(float(x), 6) for x in obs["state"]]}  # fmt: skip
    row["object_spread"] = float(row["object_spread"])
    if reached:
        row["subgoals"] = reached
    row["camera"] = _placement(env, obs)
    if hasattr(agent, "episode_extras"):
        row.update(agent.episode_extras())
    return {"row": row, "frames": frames if record else None}


def _placement(env, obs: dict) -> dict[str, float]:
    """The episode's camera relative to the centre of the task's workspace (plot-views' axes)."""
    ws = env.task.workspace
    centre = (np.asarray(ws.lo, np.float64) + np.asarray(ws.hi, np.float64)) / 2.0
    p = geo.camera_placement(obs["calib"], obs["intrinsics"], env.height, centre)
    return {k: round(v, 4) for k, v in p.items()}


def subgoal_rates(per_episode: list[dict]) -> dict[str, float]:
    """Per subgoal, the percentage of episodes that reached it (tasks without subgoals: {})."""
    names = list(per_episode[0].get("subgoals", {})) if per_episode else []
    return {n: 100.0 * sum(bool(r["subgoals"][n]) for r in per_episode) / len(per_episode) for n in names}


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95% Wilson score interval of a success probability from k successes in n trials."""
    if n == 0:
        return 0.0, 0.0
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # Clamped to bracket p: at k = 0 (or n) rounding would otherwise leave the bound 1e-16 past it.
    return min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half))
