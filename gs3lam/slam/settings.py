"""The SLAM stages' settings, built from a run configuration."""

from __future__ import annotations

from gs3lam.config import Config
from gs3lam.slam.field import InitSettings
from gs3lam.slam.mapping import ExpansionSettings, MappingSettings
from gs3lam.slam.tracking import TrackingSettings


def tracking_settings(cfg: Config) -> TrackingSettings:
    t = cfg.tracking
    return TrackingSettings(
        iterations=t.iterations,
        lr_rotation=t.lr_rotation,
        lr_translation=t.lr_translation,
        weight_color=t.weight_color,
        weight_depth=t.weight_depth,
        weight_semantic=t.weight_semantic if cfg.semantics.enabled else 0.0,
        tau_obs=t.tau_obs,
        depth_outlier_factor=t.depth_outlier_factor,
        use_observed_mask=t.use_observed_mask,
        keep_best_pose=t.keep_best_pose,
        stop_tolerance=t.stop_tolerance,
        stop_window=t.stop_window,
        normalize_ce=cfg.semantics.normalize_ce,
        cuda_graph=cfg.run.cuda_graphs,
    )


def expansion_settings(cfg: Config) -> ExpansionSettings:
    e = cfg.expansion
    return ExpansionSettings(
        enabled=e.enabled,
        use_unobserved_mask=e.use_unobserved_mask,
        tau_unobs=e.tau_unobs,
        depth_error_factor=e.depth_error_factor,
        random_fraction=e.random_fraction,
        max_gaussians=cfg.model.max_gaussians,
    )


def mapping_settings(cfg: Config) -> MappingSettings:
    m = cfg.mapping
    return MappingSettings(
        iterations=m.iterations,
        lrs={
            "means": m.lr_means,
            "log_scales": m.lr_scale,
            "quats": m.lr_rotation,
            "opacity_logits": m.lr_opacity,
            "colors": m.lr_color,
            "features": m.lr_feature,
            "decoder": m.lr_decoder,
        },
        weight_color=m.weight_color,
        ssim_weight=m.ssim_weight,
        ssim_window=m.ssim_window,
        ssim_sigma=m.ssim_sigma,
        weight_depth=m.weight_depth,
        weight_semantic=m.weight_semantic if cfg.semantics.enabled else 0.0,
        dsr=m.use_dsr,
        dsr_weight_big=m.dsr_weight_big,
        dsr_weight_small=m.dsr_weight_small,
        dsr_band_sigmas=m.dsr_sigma_band,
        keyframe_strategy=m.keyframe_strategy,
        t_opt=m.t_opt,
        lckm_window=m.lckm_window,
        lckm_sample_pixels=m.lckm_sample_pixels,
        prune_at=tuple(m.prune_iterations) if m.use_pruning else (),
        prune_opacity=m.prune_min_opacity,
        prune_big_scale=m.prune_max_scale_ratio,
        prune_small_scale=m.prune_min_scale_ratio,
        normalize_ce=cfg.semantics.normalize_ce,
        cuda_graph=cfg.run.cuda_graphs,
    )


def init_settings(cfg: Config) -> InitSettings:
    m = cfg.model
    return InitSettings(
        opacity_logit=m.init_opacity_logit,
        scale_factor=m.init_scale_factor,
        feature_range=tuple(m.feature_init_range),
    )
