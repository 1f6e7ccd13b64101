// The controller's surface: the nominal one moved by the estimate of where the true surface
// is, h'(x) = h(x) + delta_0 + g^T (y(x) - y_ref), y the nominal chart's coordinates: an
// offset delta_0 towards the free side and a tilt g (m/m) about y_ref, exact for a plane to
// first order in g and a first-order offset for the curved shapes (|grad h| = 1 on them).
#pragma once

#include <memory>

#include "model/surface.h"

namespace cathplan {

class EstimatedSurface : public Surface {
 public:
  EstimatedSurface(std::shared_ptr<const Surface> nominal, const SurfaceChart& chart)
      : nominal_(std::move(nominal)), chart_(chart) {}

  void Set(double offset, const Eigen::Vector2d& slope, const Eigen::Vector2d& y_ref) {
    offset_ = offset;
    slope_ = slope;
    y_ref_ = y_ref;
  }
  double offset() const { return offset_; }

  SurfaceValue Evaluate(const Vec3& x) const override {
    SurfaceValue v = nominal_->Evaluate(x);
    v.h += Shift(x);
    v.grad += chart_.Tangents().transpose() * slope_;
    return v;
  }
  double Value(const Vec3& x) const override { return nominal_->Value(x) + Shift(x); }
  const char* kind() const override { return nominal_->kind(); }
  bool is_flat() const override { return nominal_->is_flat(); }
  double approximation_error() const override { return nominal_->approximation_error(); }

 private:
  double Shift(const Vec3& x) const { return offset_ + slope_.dot(chart_.Coordinates(x) - y_ref_); }

  std::shared_ptr<const Surface> nominal_;
  SurfaceChart chart_;
  double offset_ = 0.0;
  Eigen::Vector2d slope_ = Eigen::Vector2d::Zero();
  Eigen::Vector2d y_ref_ = Eigen::Vector2d::Zero();
};

}  // namespace cathplan
