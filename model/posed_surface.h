// A surface moved rigidly: h(x) = h0(R^T (x - t)), for a mesh given a pose (contact.md;
// Mesh.position, Mesh.rotation) and for calibration's fit of a mesh's pose without rebuilding
// its distance grid. A point y of the base surface's own frame sits at x = R y + t in space;
// grad h = R grad h0, Hess h = R Hess h0 R^T, so h keeps every property of model/surface.h.
#pragma once

#include <memory>

#include "model/surface.h"

namespace cathplan {

class PosedSurface : public Surface {
 public:
  /// `base` not null; `rotation` orthonormal with determinant +1 (validated by the caller).
  PosedSurface(std::shared_ptr<const Surface> base, const Mat3& rotation, const Vec3& translation);

  SurfaceValue Evaluate(const Vec3& x) const override;
  double Value(const Vec3& x) const override;
  const char* kind() const override { return base_->kind(); }
  bool is_flat() const override { return base_->is_flat(); }
  double approximation_error() const override { return base_->approximation_error(); }

  const std::shared_ptr<const Surface>& base() const { return base_; }
  const Mat3& rotation() const { return R_; }
  const Vec3& translation() const { return t_; }

 private:
  std::shared_ptr<const Surface> base_;
  Mat3 R_;
  Vec3 t_;
};

/// `surface` moved by (R, t); a PosedSurface is re-posed (composed), not nested.
std::shared_ptr<const Surface> MakePosedSurface(std::shared_ptr<const Surface> surface,
                                                const Mat3& rotation, const Vec3& translation);

}  // namespace cathplan
