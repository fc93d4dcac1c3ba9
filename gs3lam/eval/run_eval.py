"""Metrics of a finished run, each with a sentence saying how it is computed."""

from __future__ import annotations

import numpy as np
import torch

from gs3lam.eval.image import confusion_matrix, depth_l1, iou_from_confusion, psnr
from gs3lam.eval.trajectory import absolute_trajectory_error
from gs3lam.slam.pose import invert_rigid
from gs3lam.slam.render import render_field


def evaluate_run(slam, every: int = 1) -> dict:
    """ATE over all frames with ground truth; rendering metrics on every `every`-th frame."""
    s, seq = slam.state, slam.sequence
    metrics: dict = {}
    descriptions: dict[str, str] = {}
    est = torch.stack(s.poses).numpy()
    gt_list = [seq[i].pose_c2w for i in range(len(s.poses))]
    with_gt = [i for i, g in enumerate(gt_list) if g is not None]  # e.g. ScanNet's -inf poses
    if len(with_gt) < 2:
        descriptions["ate_rmse_cm"] = (
            f"not computed: {len(with_gt)} of {len(gt_list)} frames have a ground-truth pose "
            "(at least 2 are needed)"
        )
    else:
        est = est[with_gt]
        gt = np.stack([gt_list[i] for i in with_gt])
        metrics["ate_frames"] = len(with_gt)
        ate = absolute_trajectory_error(est, gt, align=True)
        # The estimate starts at the identity: put its first pose on the ground truth's.
        anchored = gt[0] @ np.linalg.inv(est[0]) @ est
        raw = absolute_trajectory_error(anchored, gt, align=False)
        metrics["ate_rmse_cm"] = 100 * ate.rmse
        metrics["ate_rmse_unaligned_cm"] = 100 * raw.rmse
        descriptions["ate_rmse_cm"] = (
            "RMSE of camera centres after the rigid (rotation + translation, no scale) alignment "
            "of the estimated to the ground-truth trajectory, over all frames with a "
            "ground-truth pose (ate_frames; evo_ape -a)."
        )
        descriptions["ate_rmse_unaligned_cm"] = (
            "The same without alignment, the estimate's first pose placed on the ground truth's."
        )
    psnrs, l1s = [], []
    conf = None
    frames = list(range(0, len(s.poses), max(1, every)))
    with torch.no_grad():
        for i in frames:
            f = slam.frame(i)
            viewmat = invert_rigid(s.poses[i]).to(torch.float32).to(slam.device)
            r = render_field(s.field, viewmat, f.K, f.width, f.height, semantics=slam.semantic)
            valid = f.depth > 0
            psnrs.append(psnr(r.color, f.rgb, valid))
            l1s.append(depth_l1(r.depth, f.depth))
            if slam.semantic and f.labels is not None:
                pred = s.decoder(r.features).argmax(-1)
                c = confusion_matrix(pred, f.labels, slam.num_classes, seq.ignore_index)
                conf = c if conf is None else conf + c
    metrics["psnr_db"] = float(np.nanmean(psnrs)) if psnrs else float("nan")
    metrics["depth_l1_cm"] = 100 * float(np.nanmean(l1s)) if l1s else float("nan")
    descriptions["psnr_db"] = (
        "Mean over evaluated frames of the PSNR of the rendering at the estimated pose against "
        "the input colour, over pixels with valid depth, colours clipped to [0, 1]."
    )
    descriptions["depth_l1_cm"] = (
        "Mean over evaluated frames of the mean |rendered depth - input depth| over pixels "
        "with valid input depth (rendered depth = sum of w_i z_i)."
    )
    if conf is not None:
        miou, per_class = iou_from_confusion(conf)
        names = seq.class_names or [str(k) for k in range(slam.num_classes)]
        metrics["miou_percent"] = 100 * miou
        metrics["iou_per_class_percent"] = {names[k]: 100 * v for k, v in per_class.items()}
        descriptions["miou_percent"] = (
            "Mean IoU of the decoded argmax labels over classes present in the ground truth of "
            "the evaluated frames (pixels summed over frames; ignore label excluded)."
        )
    metrics["evaluated_frames"] = frames
    logs = s.logs
    tracked = [log for log in logs if log.index > 0]
    if tracked:
        metrics["tracking_ms_per_iteration"] = float(
            np.mean([log.tracking_ms_per_iteration for log in tracked])
        )
        metrics["mapping_ms_per_iteration"] = float(
            np.mean([log.mapping_ms_per_iteration for log in tracked])
        )
    metrics["seconds_per_frame"] = float(np.mean([log.seconds for log in logs])) if logs else 0.0
    metrics["total_seconds"] = float(sum(log.seconds for log in logs))
    metrics["gaussians"] = s.field.num_gaussians
    metrics["frames"] = len(s.poses)
    descriptions["tracking_ms_per_iteration"] = "Wall time of tracking divided by iterations."
    descriptions["seconds_per_frame"] = "Wall time per frame: tracking, expansion and mapping."
    metrics["descriptions"] = descriptions
    return metrics
