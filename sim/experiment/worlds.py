"""The world study of the reproduction: the vision's recall, precision and coverage in the
plain world and in the cluttered one, on the same seeded random views (the scorecard's
``clutter-v1`` protocol, :func:`sim.evaluate.evaluate`), each world's detector as the rendered
sensor runs it."""
from __future__ import annotations

from dataclasses import replace

from .config import ExperimentConfig


def world_scene_config(cfg: ExperimentConfig, world: str):
    """``cfg.scene`` in ``world`` (the plain world has no other robots)."""
    if world == getattr(cfg.scene, "world", "plain"):
        return cfg.scene
    changes = {"world": world}
    if world == "plain" and hasattr(cfg.scene, "n_robots"):
        changes["n_robots"] = None
    return replace(cfg.scene, **changes)


def world_study(cfg: ExperimentConfig, progress: bool = True) -> dict:
    """``{world: Scorecard.summary()}`` (``clutter-v1``) for ``plain`` and the scene's world,
    over ``cfg.world_views`` views (seed ``cfg.seed``; lighting drawn from
    ``cfg.lighting_randomization`` per view where it is set)."""
    from tqdm import tqdm

    from ..evaluate import CLUTTER_VERSION, builtin_detector, evaluate
    from ..scene import SoccerScene

    worlds = ["plain"] + [w for w in (getattr(cfg.scene, "world", "plain"),) if w != "plain"]
    out = {}
    for world in worlds:
        with SoccerScene(world_scene_config(cfg, world)) as scene:
            bar = (lambda it, w=world: tqdm(it, desc=f"views {w}", unit="view",
                                            disable=not progress))
            card = evaluate(builtin_detector(scene), scene=scene, views=cfg.world_views,
                            seed=cfg.seed, protocol=CLUTTER_VERSION,
                            lighting_randomization=cfg.lighting_randomization, progress=bar)
        out[world] = card.summary()
    return out


def worlds_section(summary: dict) -> list[str]:
    """Markdown lines: the world study's table (nothing when it did not run)."""
    worlds = summary.get("worlds")
    if not worlds:
        return []
    pct = lambda v: "n/a" if v is None else f"{100 * v:.1f} %"  # noqa: E731
    lines = ["", "## Vision in the plain and the robocup world", "",
             "The scene's detector (`sim.vision_presets.scene_detector`) on the same seeded "
             "random views in each world (`sim.evaluate`, protocol clutter-v1: random pose, "
             "pan, other robots "
             "and ball, some robots placed between camera and landmark; lighting "
             "randomised per view where the run randomises it). Recall: landmarks at least "
             "80 % visible within 2 m found at the right place; precision: detections that "
             "are a landmark where it is; coverage: correct detections inside the 95 % χ² "
             "gate of their reported (u_l, u_r) covariance (0.95 when honest).", "",
             "| world | views | recall (≥ 80 % visible, < 2 m) | precision | coverage (95 % "
             "gate) | wrong landmark | < 50 % visible reported / beyond 3σ | false positives "
             "by what they sit on |", "|---|---|---|---|---|---|---|---|"]
    for world, s in worlds.items():
        # false_by_surface; summaries written before it had that name call it false_positives
        by_surface = s.get("false_by_surface", s.get("false_positives", {}))
        fp = ", ".join(f"{k} {v}" for k, v in by_surface.items()) or "none"
        lines.append(f"| {world} | {s['meta']['views']} | {pct(s['recall_80pct_visible_2m'])} "
                     f"(n {s['n_expected']}) | {pct(s['precision'])} | {pct(s['coverage_95'])} "
                     f"| {s['wrong_assignments']} | {s['occluded_reported']} / "
                     f"{s['occluded_confident_wrong']} | {fp} |")
    return lines
