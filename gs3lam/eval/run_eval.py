"""Metrics of a run, each with a sentence saying how it is computed.

`evaluate(slam)` works on a live run (the end of gs3lam-run) and on one reloaded from its
output folder (gs3lam-eval) alike: it re-renders the map at the estimated poses.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from gs3lam.eval.image import SemanticTally, depth_l1, iou_from_confusion, psnr, ssim
from gs3lam.eval.lpips_metric import load_lpips
from gs3lam.eval.trajectory import (
    absolute_trajectory_error,
    first_pose_alignment,
    relative_pose_error,
)
from gs3lam.slam.pose import invert_rigid
from gs3lam.slam.render import render_field

RPE_DELTA = 1  # frames between the two poses of an RPE pair (evo_rpe's default)
SAMPLE_FRAMES = 4  # frames kept for the rendered-vs-input plot


@dataclass(frozen=True)
class FrameSample:
    """Input and rendering of one frame, numpy, for the plots."""

    index: int
    rgb: np.ndarray  # [H, W, 3] input colour in [0, 1]
    depth: np.ndarray  # [H, W] input depth, metres (0 = invalid)
    labels: np.ndarray | None  # [H, W] input class ids
    rendered_rgb: np.ndarray  # [H, W, 3] clipped to [0, 1]
    rendered_depth: np.ndarray  # [H, W] metres
    rendered_labels: np.ndarray | None  # [H, W] decoded argmax class ids


@dataclass
class Evaluation:
    metrics: dict
    est_c2w: np.ndarray  # [N, 4, 4]
    gt_c2w: np.ndarray | None  # [len(gt_frames), 4, 4]; None with fewer than 2 such frames
    gt_frames: list[int] = field(default_factory=list)  # frames with a ground-truth pose
    per_frame: dict[str, dict[int, float]] = field(default_factory=dict)  # column -> frame -> v
    confusion: np.ndarray | None = None  # [K, K] rows ground truth, columns prediction
    class_names: list[str] = field(default_factory=list)
    class_colors: np.ndarray | None = None  # [K, 3] uint8
    samples: list[FrameSample] = field(default_factory=list)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _nanmean(values) -> float:
    values = [v for v in values if np.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


def _trajectory_metrics(ev: Evaluation, metrics: dict, text: dict) -> None:
    gt, frames = ev.gt_c2w, ev.gt_frames
    if gt is None:
        text["ate_rmse_cm"] = (
            f"not computed: {len(frames)} of {len(ev.est_c2w)} frames have a ground-truth pose "
            "(at least 2 are needed)"
        )
        return
    est = ev.est_c2w[frames]  # e.g. ScanNet's -inf poses are left out
    metrics["ate_frames"] = len(frames)
    text["ate_frames"] = "Frames with a ground-truth pose, over which the trajectory is scored."
    ate = absolute_trajectory_error(est, gt, align=True)
    # The estimate starts at the identity: put its first pose on the ground truth's.
    raw = absolute_trajectory_error(first_pose_alignment(est, gt) @ est, gt, align=False)
    rpe = relative_pose_error(est, gt, RPE_DELTA)
    metrics["ate_rmse_cm"] = 100 * ate.rmse
    metrics["ate_max_cm"] = 100 * float(ate.errors.max())
    metrics["ate_rmse_unaligned_cm"] = 100 * raw.rmse
    metrics["rpe_translation_rmse_cm"] = 100 * rpe.translation_rmse
    metrics["rpe_rotation_rmse_deg"] = rpe.rotation_rmse_deg
    metrics["rpe_delta_frames"] = RPE_DELTA
    ev.per_frame["ate_cm"] = {frames[i]: 100 * float(e) for i, e in enumerate(ate.errors)}
    text["ate_rmse_cm"] = (
        "RMSE of camera centres after the rigid (rotation + translation, no scale) least-squares "
        "alignment (Umeyama) of the estimated to the ground-truth centres, over all frames with "
        "a ground-truth pose (ate_frames; evo_ape tum ... -a)."
    )
    text["ate_max_cm"] = "Largest camera-centre error after that alignment."
    text["ate_rmse_unaligned_cm"] = (
        "RMSE of camera centres without a fit: the estimate's first pose is placed on the "
        "ground truth's (the run starts at the identity), the rest follows rigidly."
    )
    text["rpe_translation_rmse_cm"] = (
        "RMSE over pairs (i, i + rpe_delta_frames) of the translation of "
        "(G_i^-1 G_i+d)^-1 (E_i^-1 E_i+d), G ground truth, E estimate (evo_rpe, trans_part)."
    )
    text["rpe_rotation_rmse_deg"] = "The same pairs: RMSE of the rotation angle of that error."
    text["rpe_delta_frames"] = "Frames between the two poses of an RPE pair."


def evaluate(slam, every: int = 1, lpips: bool = True) -> Evaluation:
    """Trajectory metrics over all frames; rendering metrics on every `every`-th frame."""
    s, seq = slam.state, slam.sequence
    n = len(s.poses)
    if n == 0 or s.field is None:
        raise ValueError("the run has no processed frame to evaluate")
    gt_list = [seq[i].pose_c2w for i in range(n)]
    gt_frames = [i for i, g in enumerate(gt_list) if g is not None]
    ev = Evaluation(
        metrics={},
        est_c2w=torch.stack(s.poses).numpy(),
        gt_c2w=np.stack([gt_list[i] for i in gt_frames]) if len(gt_frames) >= 2 else None,
        gt_frames=gt_frames,
    )
    metrics: dict = {}
    text: dict[str, str] = {}
    _trajectory_metrics(ev, metrics, text)
    _rendering_metrics(slam, ev, every, lpips, metrics, text)
    _run_statistics(slam, ev, metrics, text)
    # A metric that could not be computed keeps its description, which says why.
    metrics["descriptions"] = {
        k: v for k, v in text.items() if k in metrics or v.startswith("not computed")
    }
    ev.metrics = metrics
    return ev


def _rendering_metrics(slam, ev: Evaluation, every: int, use_lpips: bool, metrics, text) -> None:
    s, seq, device = slam.state, slam.sequence, slam.device
    frames = list(range(0, len(s.poses), max(1, every)))
    lpips_fn, lpips_reason = load_lpips(device) if use_lpips else (None, "skipped: --no-lpips")
    columns = {name: {} for name in ("psnr_db", "ssim", "depth_l1_cm", "lpips_alex")}
    tally = SemanticTally(slam.num_classes, seq.ignore_index)
    render_seconds = []
    picks = {int(j) for j in np.linspace(0, len(frames) - 1, min(SAMPLE_FRAMES, len(frames)))}
    with torch.no_grad():
        for j, i in enumerate(frames):
            f = slam.frame(i)
            viewmat = invert_rigid(s.poses[i]).to(torch.float32).to(device)
            _sync(device)
            start = time.perf_counter()
            r = render_field(s.field, viewmat, f.K, f.width, f.height, semantics=slam.semantic)
            _sync(device)
            render_seconds.append(time.perf_counter() - start)
            columns["psnr_db"][i] = psnr(r.color, f.rgb, f.depth > 0)
            columns["ssim"][i] = ssim(r.color, f.rgb)
            columns["depth_l1_cm"][i] = 100 * depth_l1(r.depth, f.depth)
            if lpips_fn is not None:
                columns["lpips_alex"][i] = lpips_fn(r.color, f.rgb)
            pred = None
            if slam.semantic and s.decoder is not None:
                pred = s.decoder(r.features).argmax(-1)
                if f.labels is not None:
                    tally.add(pred, f.labels)
            if j in picks:
                ev.samples.append(FrameSample(
                    i, f.rgb.cpu().numpy(), f.depth.cpu().numpy(),
                    None if f.labels is None else f.labels.cpu().numpy(),
                    r.color.clamp(0, 1).cpu().numpy(), r.depth.cpu().numpy(),
                    None if pred is None else pred.cpu().numpy(),
                ))  # fmt: skip
    ev.per_frame.update({k: v for k, v in columns.items() if v})
    metrics["psnr_db"] = _nanmean(columns["psnr_db"].values())
    metrics["ssim"] = _nanmean(columns["ssim"].values())
    metrics["depth_l1_cm"] = _nanmean(columns["depth_l1_cm"].values())
    metrics["lpips_alex"] = _nanmean(columns["lpips_alex"].values()) if lpips_fn else lpips_reason
    text["psnr_db"] = (
        "Mean over evaluated frames of the PSNR of the rendering at the estimated pose against "
        "the input colour, over pixels with valid depth, colours clipped to [0, 1]."
    )
    text["ssim"] = (
        "Mean over evaluated frames of SSIM (11x11 Gaussian window, sigma 1.5, C1 = 0.01^2, "
        "C2 = 0.03^2, window positions inside the image, RGB channels averaged) of the "
        "rendering against the input colour, whole image."
    )
    text["depth_l1_cm"] = (
        "Mean over evaluated frames of the mean |rendered depth - input depth| over pixels "
        "with valid input depth (rendered depth = sum of w_i z_i)."
    )
    text["lpips_alex"] = (
        "Mean over evaluated frames of LPIPS (AlexNet, lpips package, inputs scaled to "
        "[-1, 1]) of the rendering against the input colour; only with locally stored weights."
    )
    # FPS: the first render may include one-off costs (allocations, kernel loading).
    timed = render_seconds[1:] if len(render_seconds) > 1 else render_seconds
    metrics["render_fps"] = len(timed) / sum(timed) if sum(timed) > 0 else float("nan")
    metrics["render_resolution"] = [seq.width, seq.height]
    text["render_fps"] = (
        "Frames per second of one forward render (colour, depth, alpha"
        + (" and semantic features" if slam.semantic else "")
        + ", no gradients) of the final map at dataset resolution on the run's device, "
        "device synchronised around each call; the evaluated frames, the first left out as "
        "warm-up."
    )
    text["render_resolution"] = "[width, height] of the rendered frames."
    if tally.confusion is not None:
        _semantic_metrics(slam, ev, tally, metrics, text)
    metrics["evaluated_frames"] = frames
    text["evaluated_frames"] = "Frames of the rendering metrics: every eval.every-th frame."


def _semantic_metrics(slam, ev: Evaluation, tally: SemanticTally, metrics, text) -> None:
    seq = slam.sequence
    miou, per_class = iou_from_confusion(tally.confusion)
    names = seq.class_names or [str(k) for k in range(slam.num_classes)]
    metrics["miou_percent"] = 100 * miou
    metrics["iou_per_class_percent"] = {names[k]: 100 * v for k, v in per_class.items()}
    metrics["miou_away_from_boundaries_percent"] = 100 * iou_from_confusion(tally.confusion_away)[0]
    metrics["semantic_errors_near_boundaries_percent"] = _percent(
        tally.wrong_pixels_near_boundary, tally.wrong_pixels
    )
    metrics["labelled_pixels_near_boundaries_percent"] = _percent(
        tally.labelled_pixels_near_boundary, tally.labelled_pixels
    )
    text["miou_percent"] = (
        "Mean IoU of the decoded argmax labels over classes present in the ground truth of "
        "the evaluated frames (pixels summed over frames; ignore label excluded)."
    )
    text["iou_per_class_percent"] = (
        "IoU = TP / (TP + FP + FN) per class present in the ground truth, same pixels."
    )
    band = (
        "the boundary band (ground-truth pixels with a 4-neighbour of another label, the "
        "ignore label included, and their 4-neighbours: about 4 px wide across a boundary)"
    )
    text["miou_away_from_boundaries_percent"] = (
        f"mIoU as above over the pixels outside {band}, averaged over the classes that have "
        "ground truth there (a class thin enough to lie inside the band drops out); null "
        "when no labelled pixel lies outside it."
    )
    text["semantic_errors_near_boundaries_percent"] = (
        f"Share of the wrongly labelled pixels (ignore label excluded) that lie in {band}; "
        "to be read against labelled_pixels_near_boundaries_percent: far above it means "
        "boundaries drawn a pixel or two off (or objects too thin to leave the band) rather "
        "than objects confused. Null when no pixel is labelled wrongly."
    )
    text["labelled_pixels_near_boundaries_percent"] = (
        f"Share of the labelled pixels (ignore label excluded) that lie in {band}."
    )
    ev.confusion = tally.confusion.numpy()
    ev.class_names = list(names)
    ev.class_colors = seq.class_colors


def _percent(part: int, whole: int) -> float:
    return 100 * part / whole if whole else float("nan")


LOG_COLUMNS = ("tracking_loss", "mapping_loss", "gaussians", "added", "pruned",
               "tracking_iterations", "tracking_ms_per_iteration", "mapping_ms_per_iteration",
               "seconds", "peak_rss_mib", "cuda_max_allocated_mib")  # fmt: skip


def log_columns(logs) -> dict[str, dict[int, float]]:
    """The SLAM loop's per-frame records as columns: name -> frame -> value."""
    return {name: {log.index: float(getattr(log, name)) for log in logs} for name in LOG_COLUMNS}


def _run_statistics(slam, ev: Evaluation, metrics: dict, text: dict) -> None:
    s = slam.state
    logs = s.logs
    tracked = [log for log in logs if log.index > 0]
    ev.per_frame.update(log_columns(logs))
    if tracked:
        metrics["tracking_ms_per_iteration"] = _nanmean(
            [log.tracking_ms_per_iteration for log in tracked]
        )
        metrics["tracking_iterations_per_frame"] = _nanmean(
            [log.tracking_iterations for log in tracked]
        )
        metrics["mapping_ms_per_iteration"] = _nanmean(
            [log.mapping_ms_per_iteration for log in tracked]
        )
        metrics["seconds_per_frame"] = _nanmean([log.seconds for log in tracked])
    first = [log for log in logs if log.index == 0]
    if first:
        metrics["first_frame_seconds"] = first[0].seconds
    metrics["total_seconds"] = float(sum(log.seconds for log in logs))
    rss = [log.peak_rss_mib for log in logs if np.isfinite(log.peak_rss_mib)]
    metrics["peak_rss_mib"] = max(rss) if rss else float("nan")
    cuda = [log.cuda_max_allocated_mib for log in logs if np.isfinite(log.cuda_max_allocated_mib)]
    if cuda:  # the run was on CUDA
        metrics["cuda_max_allocated_mib"] = max(cuda)
    metrics["renders_over_capacity"] = int(sum(log.over_capacity for log in logs))
    metrics["gaussians"] = s.field.num_gaussians
    metrics["frames"] = len(s.poses)
    metrics["device"] = str(slam.device)
    text["tracking_ms_per_iteration"] = (
        "Wall time of a frame's tracking loop divided by its iterations, mean over frames "
        "after the first (each iteration: render, loss, backward, Adam step)."
    )
    text["tracking_iterations_per_frame"] = (
        "Tracking iterations run per frame, mean over frames after the first: "
        "tracking.iterations, or fewer where tracking.stop_tolerance stopped a frame early."
    )
    text["mapping_ms_per_iteration"] = (
        "Wall time of a frame's mapping loop divided by its iterations, mean over frames "
        "after the first."
    )
    text["seconds_per_frame"] = (
        "Wall time per frame after the first: loading, tracking, expansion, mapping, keyframes."
    )
    text["first_frame_seconds"] = "Wall time of frame 0: initialisation and its longer mapping."
    text["total_seconds"] = "Sum of the per-frame wall times (evaluation not included)."
    text["peak_rss_mib"] = (
        "Largest resident set size of the run's process (getrusage ru_maxrss), MiB; the "
        "largest over sessions of a resumed run."
    )
    text["cuda_max_allocated_mib"] = "torch.cuda.max_memory_allocated during the run, MiB."
    text["renders_over_capacity"] = (
        "Sync-free renders (run.sync_free_renders) that needed more intersections than their "
        "capacity: that frame's tracking was redone, or those mapping steps skipped."
    )
    text["gaussians"] = "Gaussians in the final map."
    text["frames"] = "Frames processed."
    text["device"] = "Device of this evaluation's renders (render_fps)."


def evaluate_run(slam, every: int = 1) -> dict:
    """The metrics dict of `evaluate` (kept for callers that need only the numbers)."""
    return evaluate(slam, every).metrics
