// Pinhole camera with a world-to-camera pose (OpenCV axes: x right, y down,
// z forward; the centre of pixel (u, v) is at image coordinates (u, v)).
#pragma once

#include "common.h"

namespace gs3lam {

struct Camera {
  Mat3 R;  // world-to-camera rotation (viewmat[:3, :3])
  Vec3 t;  // world-to-camera translation (viewmat[:3, 3])
  float fx, fy, cx, cy;
  int width, height;
  float near_plane, far_plane;

  // Clamp range of x/z and y/z used by the projection Jacobian, so that
  // Gaussians far outside the view do not get absurd screen footprints.
  GS3LAM_HD float ratio_x_min() const { return -(cx + kFrustumMargin * width) / fx; }
  GS3LAM_HD float ratio_x_max() const { return (width - 1 - cx + kFrustumMargin * width) / fx; }
  GS3LAM_HD float ratio_y_min() const { return -(cy + kFrustumMargin * height) / fy; }
  GS3LAM_HD float ratio_y_max() const { return (height - 1 - cy + kFrustumMargin * height) / fy; }

  GS3LAM_HD int tiles_x() const { return (width + kTileSize - 1) / kTileSize; }
  GS3LAM_HD int tiles_y() const { return (height + kTileSize - 1) / kTileSize; }
};

// viewmat: [4, 4] row-major world-to-camera; K: [3, 3] row-major intrinsics.
GS3LAM_HD Camera make_camera(const float* viewmat, const float* K, int width, int height,
                             float near_plane, float far_plane) {
  Camera cam;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) cam.R.m[r][c] = viewmat[r * 4 + c];
  cam.t = {viewmat[3], viewmat[7], viewmat[11]};
  cam.fx = K[0];
  cam.fy = K[4];
  cam.cx = K[2];
  cam.cy = K[5];
  cam.width = width;
  cam.height = height;
  cam.near_plane = near_plane;
  cam.far_plane = far_plane;
  return cam;
}

}  // namespace gs3lam
