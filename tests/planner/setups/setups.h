// The planner's test set-ups: model files of our own (made by make_setups.py next to this
// file) with the start currents, workspace centre and path size that go with each, and
// the random smooth closed paths they are planned on. Shared by tests/planner and
// benchmarks/planner_bench.cc.
#pragma once

#include <cmath>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "model/model_io.h"

#ifndef CATHPLAN_PLANNER_SETUPS_DIR
#error "CATHPLAN_PLANNER_SETUPS_DIR must name tests/planner/setups"
#endif

namespace cathplan::setups {

struct Setup {
  const char* name;            // tests/planner/setups/NAME.json
  const char* what;
  std::vector<double> start;   // start currents (A): the tip pressed on the surface
  double start_force;          // N, at the start (measured, for the record)
  Eigen::Vector2d center;      // workspace centre of the paths (m), surface coordinates
  double size;                 // path size (m): radius of the circle, etc. (Trajectory)
};

/// Five set-ups: base orientations -y, +x, oblique and the bundled tilt; surfaces at 0, 30
/// (in and out of the bending plane) and 60 degrees from the clamp's axis; start forces 1.3
/// to 55 mN; the authors' two-coil-set catheter with the field across it (its thin band of
/// stable contact: paths 8 mm across).
inline const std::vector<Setup>& All() {
  static const std::vector<Setup> setups = {
      {"ramp30-hanging", "paper tube hanging along -y, 30 deg ramp in its bending plane",
       {-0.1058, 0.1709, 0.2981, 0.2961, 0.2595, 0.2685}, 0.0120, {-0.036, 0.014}, 0.008},
      {"wall-precurved", "short stiff pre-curved tube clamped along +x, a wall square to the clamp (0 deg)",
       {0.1789, -0.0200, 0.2694, 0.1134, 0.1372, -0.0510}, 0.0550, {0.0, 0.0155}, 0.004},
      {"oblique60-soft", "long soft 12-joint tube clamped obliquely, surface at 60 deg",
       {0.2983, 0.2595, -0.2231, 0.2994, -0.1583, -0.0621}, 0.0013, {0.011, -0.030}, 0.008},
      {"outofplane30", "paper tube at the bundled clamp, surface tilted 30 deg out of the bending plane",
       {0.0500, 0.1180, 0.2992, 0.2817, -0.2522, -0.1379}, 0.0065, {-0.060, 0.026}, 0.006},
      {"paper-field-across", "the authors' two-coil-set catheter, the field across it (world y)",
       {-0.0622, -0.2356, 0.0059, -0.2387, -0.1268, -0.1609}, 0.0047, {0.033, 0.012}, 0.004},
  };
  return setups;
}

inline std::string Path(const Setup& s) {
  return std::string(CATHPLAN_PLANNER_SETUPS_DIR) + "/" + s.name + ".json";
}

/// The set-up's model, validated; false with a message when the file is missing or bad.
inline bool Load(const Setup& s, Model* model, std::string* error) {
  std::ifstream f(Path(s));
  if (!f) {
    *error = "cannot read " + Path(s);
    return false;
  }
  std::stringstream text;
  text << f.rdbuf();
  v1::Model proto;
  return ParseModelJson(text.str(), &proto, model, error);
}

inline Eigen::VectorXd StartCurrents(const Setup& s) {
  return Eigen::Map<const Eigen::VectorXd>(s.start.data(), static_cast<Eigen::Index>(s.start.size()));
}

/// sigma for a path of this size: 2 mm for paths 10 mm across and more, 1 mm below.
inline double Step(double size) { return 2.0 * size >= 0.010 ? 0.002 : 0.001; }

/// A random smooth closed path through `center`'s neighbourhood: three harmonics with random
/// amplitudes (falling as 1/k) and phases, scaled so that its largest excursion from its
/// start is `size`, sampled at most `spacing` apart, closed (the last point is the first).
inline std::vector<Eigen::Vector2d> RandomClosedPath(const Eigen::Vector2d& center, double size,
                                                     double spacing, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> U(-1.0, 1.0);
  double a[3], b[3], p[3], q[3];
  for (int k = 0; k < 3; ++k) {
    a[k] = U(rng) / (k + 1);
    b[k] = U(rng) / (k + 1);
    p[k] = M_PI * U(rng);
    q[k] = M_PI * U(rng);
  }
  auto f = [&](double t) {
    Eigen::Vector2d y(0.0, 0.0);
    for (int k = 0; k < 3; ++k) {
      y[0] += a[k] * std::cos((k + 1) * t + p[k]);
      y[1] += b[k] * std::sin((k + 1) * t + q[k]);
    }
    return y;
  };
  double extent = 0.0, length = 0.0;
  for (int i = 0; i < 1000; ++i) {
    const double t0 = 2 * M_PI * i / 1000, t1 = 2 * M_PI * (i + 1) / 1000;
    extent = std::max(extent, (f(t0) - f(0.0)).cwiseAbs().maxCoeff());
    length += (f(t1) - f(t0)).norm();
  }
  const double scale = size / extent;
  const int n = std::max(8, static_cast<int>(std::ceil(length * scale / spacing)));
  std::vector<Eigen::Vector2d> out;
  const Eigen::Vector2d y0 = f(0.0);
  for (int k = 0; k <= n; ++k) out.push_back(center + (f(2 * M_PI * (k % n) / n) - y0) * scale);
  return out;
}

}  // namespace cathplan::setups
