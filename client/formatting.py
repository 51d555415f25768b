"""Text the client CLI and the demo print: the grasp table and the server's model info."""

from __future__ import annotations

from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.sdk import Detection

SHOWN_GRASPS = 10  # rows printed and grippers drawn: more hides the scene


def grasp_table(detection: Detection, shown: int = SHOWN_GRASPS) -> str:
    """The best ``shown`` grasps as a text table, with the model and the total time."""
    g = detection.grasps
    total = detection.timings_ms.get("total")
    timing = f", {total:.1f} ms" if total is not None else ""
    lines = [f"{len(g)} grasps from {detection.model_name} {detection.model_version} "
             f"in the {detection.frame_id} frame{timing}"]
    if len(g):
        lines.append(f"{'rank':>4} {'score':>6} {'width':>6}  {'position (m)':<26} approach")
    for i in range(min(len(g), shown)):
        position = " ".join(f"{v:+.3f}" for v in g.translations[i])
        approach = " ".join(f"{v:+.2f}" for v in g.approaches[i])
        lines.append(f"{i + 1:>4} {g.scores[i]:6.3f} {g.widths[i]:6.3f}  {position:<26} {approach}")
    return "\n".join(lines)


def describe_model_info(info: pb.ModelInfo) -> str:
    """GetModelInfo as a few aligned lines: the server, its models, the gripper and the limits."""
    g, limits = info.gripper, info.limits
    lines = [f"server   {info.server_version or '?'}"]
    lines += [f"model    {m.kind or '?'}: {m.name} {m.version}" for m in info.models]
    lines.append(f"gripper  {g.name}: max_width {g.max_width:.3f} m, height {g.height:.3f} m, "
                 f"finger_width {g.finger_width:.3f} m, depth_base {g.depth_base:.3f} m")
    lines.append(f"limits   max_points {limits.max_points}, max_depth_pixels {limits.max_depth_pixels}, "
                 f"max_grasps {limits.max_grasps} (default {limits.default_max_grasps}), "
                 f"max_seeds {limits.max_seeds} (default {limits.default_num_seeds}), "
                 f"grasps_per_seed {limits.max_grasps_per_seed} "
                 f"(default {limits.default_grasps_per_seed}), max_range_m {limits.max_range_m:g}")
    return "\n".join(lines)
