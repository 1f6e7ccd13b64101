// `cathplan track` (calibration.md § cathplan track): the controller (controller.h) against
// a simulated catheter that is not its model (plant.h), with noisy, delayed measurements.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "cathplan/v1/cathplan.pb.h"
#include "tracking/controller.h"
#include "tracking/plant.h"

namespace cathplan {

/// Gaussian noise that every client can reproduce: splitmix64, and Box-Muller on two
/// uniforms u1 = (x1 >> 11 + 1) 2^-53, u2 = (x2 >> 11) 2^-53 per draw (the Python client's
/// copy is clients/python/cathplan_client/track.py).
class PortableNormal {
 public:
  explicit PortableNormal(uint64_t seed) : state_(seed) {}
  double Next();
  Vec3 Next3(double sigma) {
    const double a = Next(), b = Next(), c = Next();
    return sigma * Vec3(a, b, c);
  }

 private:
  uint64_t NextBits();
  uint64_t state_;
};

struct TrackRunOptions {
  TrackingOptions controller;  // controller.delay is also the plant's delay
  double noise = 2e-4;         // m per axis
  uint64_t seed = 1;
  /// A measurement every this many control steps (the imaging period); 1: every step.
  int period_steps = 1;
  /// A step whose true tip moves more than this many plan steps (sigma) has snapped.
  double snap_steps = 4.0;
  /// Settle the plant onto its surface at via point 0 before the tracked path, by the
  /// controller on measurements (TrackingController::BeginSettle / SettleStep: the nominal
  /// model and the noisy, delayed tip only; task_space or open_loop), then track from there.
  /// Those steps are recorded with via_index -1 and count in no error.
  bool settle = false;
  /// Instead, the oracle's settle (tracking/settle.h): the plant follows Algorithm 1's plan
  /// on ITSELF up to that plan's first path step (a perfect model, which no controller
  /// has), then the controller starts there (StartOnPath). For comparison only.
  bool settle_oracle = false;
  /// After the oracle's settle, this many steps of positioning on fresh measurements
  /// (TrackingController::Settle).
  int settle_iterations = 0;
};

struct TrackStepRecord {
  VectorXd currents;
  Vec3 true_tip = Vec3::Zero();
  Eigen::Vector2d true_surface = Eigen::Vector2d::Zero();  // in the NOMINAL chart
  Vec3 measured_tip = Vec3::Zero();   // what the controller was given at this step
  Eigen::Vector2d desired = Eigen::Vector2d::Zero();
  Eigen::Vector2d bias = Eigen::Vector2d::Zero();  // the controller's estimate after it
  Eigen::Matrix2d jacobian_correction = Eigen::Matrix2d::Zero();  // its G^
  double normal_offset = 0.0;         // its delta^ (m)
  double estimated_force = 0.0;       // its lambda^ (N)
  bool sticking = false;              // the plant's tip sticks (friction)
  double error = 0.0;                 // distance to the via polyline (m)
  bool in_contact = false;
  double contact_force = 0.0;
  int via_index = -1;
};

struct TrackResult {
  Status status = Status::kNotConverged;
  std::string message;
  std::vector<TrackStepRecord> steps;  // steps[0]: the start
  int first_path_step = -1;
  double rms_error = 0.0;   // m, true tip, from first_path_step on
  double max_error = 0.0;
  double solve_seconds = 0.0;
  double plan_seconds = 0.0;       // the nominal plan (feedforward)
  double control_seconds = 0.0;    // controller: estimate + update + nominal re-solve
  double plant_seconds = 0.0;      // the plant's re-solves
  int control_steps = 0;
  /// The nominal plan's time per step (its updates and re-solves), for the comparison.
  double plan_step_seconds = 0.0;
  bool is_success() const { return status == Status::kOk; }
};

/// Checks that the plant has the controller's layout (calibration.md: same links, joints,
/// actuators). False with *why.
bool SameLayout(const Model& nominal, const Model& truth, std::string* why);

/// The whole experiment. The controller sees `nominal` only.
TrackResult RunTrack(const Model& nominal, const Model& truth, const VectorXd& start_currents,
                     const std::vector<Eigen::Vector2d>& via, const TrackRunOptions& options);

/// The TrackRun message (calibration.md).
void ToProto(const TrackResult& run, v1::TrackRun* out);
/// step,via_index,in_contact,contact_force,desired_y1,desired_y2,true_y1,true_y2,error,
/// true_x,true_y,true_z,measured_x,measured_y,measured_z,bias_y1,bias_y2,G11,G21,G12,G22,
/// normal_offset,estimated_force,sticking,u_1..u_3m
std::string TrackCsv(const TrackResult& run);
/// The desired path, the true tip and the measurements (closed loop, and `open_loop` when
/// given) on the surface, and the error against the step, with gnuplot (.svg or .png).
bool PlotTrack(const TrackResult& run, const TrackResult* open_loop,
               const std::vector<Eigen::Vector2d>& via, const SurfaceChart& chart,
               const std::string& title, const std::string& path, std::string* why);

}  // namespace cathplan
