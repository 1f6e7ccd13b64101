#include "model/posed_surface.h"

#include <utility>

namespace cathplan {

PosedSurface::PosedSurface(std::shared_ptr<const Surface> base, const Mat3& rotation,
                           const Vec3& translation)
    : base_(std::move(base)), R_(rotation), t_(translation) {}

SurfaceValue PosedSurface::Evaluate(const Vec3& x) const {
  const SurfaceValue v = base_->Evaluate(R_.transpose() * (x - t_));
  SurfaceValue out;
  out.h = v.h;
  out.grad = R_ * v.grad;
  out.hess = R_ * v.hess * R_.transpose();
  return out;
}

double PosedSurface::Value(const Vec3& x) const { return base_->Value(R_.transpose() * (x - t_)); }

std::shared_ptr<const Surface> MakePosedSurface(std::shared_ptr<const Surface> surface,
                                                const Mat3& rotation, const Vec3& translation) {
  // (R, t) o (R0, t0): x = R (R0 y + t0) + t.
  if (const auto* posed = dynamic_cast<const PosedSurface*>(surface.get())) {
    return std::make_shared<PosedSurface>(posed->base(), rotation * posed->rotation(),
                                          rotation * posed->translation() + translation);
  }
  return std::make_shared<PosedSurface>(std::move(surface), rotation, translation);
}

}  // namespace cathplan
