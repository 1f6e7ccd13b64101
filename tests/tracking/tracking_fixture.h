// What the tracking tests share (review D3/D4): the planner's set-ups loaded as tracking
// rigs, their options scaled with the path, and the honesty check (a replay of a run's
// commanded currents on a fresh plant).
#pragma once

#include <algorithm>
#include <fstream>
#include <sstream>
#include <string>

#include "tests/fixtures.h"
#include "tests/planner/setups/setups.h"
#include "tracking/track.h"

namespace cathplan::testing {

struct LoadedSetup {
  v1::Model proto;
  Model model;
};

inline LoadedSetup LoadSetup(const setups::Setup& s) {
  LoadedSetup l;
  std::ifstream f(setups::Path(s));
  std::stringstream text;
  text << f.rdbuf();
  std::string error;
  EXPECT_TRUE(ParseModelJson(text.str(), &l.proto, &l.model, &error)) << s.name << ": " << error;
  return l;
}

/// The bundled catheter's 8 mm circle has noise 0.2 mm and sigma 2 mm: a set-up's scale
/// with its path.
inline double SetupScale(const setups::Setup& s) { return s.size / 0.008; }

/// Noise 0.2 mm x the scale, delay 1, the set-up's sigma.
inline TrackRunOptions SetupOptions(const setups::Setup& s) {
  TrackRunOptions o;
  o.controller.plan.step = setups::Step(s.size);
  o.noise = o.controller.measurement_noise = 2e-4 * SetupScale(s);
  o.controller.delay = 1;
  return o;
}

inline std::vector<Eigen::Vector2d> SetupCircle(const setups::Setup& s, const TrackRunOptions& o) {
  return Trajectory("circle", s.center, s.size, 2.0 * o.controller.plan.step);
}

/// The largest distance between a run's recorded true tips and those of a fresh plant
/// stepped through the run's commanded currents (steps[0] is the start). False with *why
/// when the replay's plant fails; with `sticking`, the tip's stick/slip flags must agree
/// too (*mismatches counts those that do not).
inline bool ReplayRun(const Model& truth, const TrackResult& run, double* worst, std::string* why,
                      int* mismatches = nullptr) {
  QuasistaticPlant replay(truth);
  if (run.steps.empty() || !replay.Start(run.steps[0].currents, why)) return false;
  *worst = (replay.state().tip - run.steps[0].true_tip).norm();
  if (mismatches) *mismatches = 0;
  for (size_t k = 1; k < run.steps.size(); ++k) {
    if (!replay.Step(run.steps[k].currents, why)) {
      *why = "step " + std::to_string(k) + ": " + *why;
      return false;
    }
    *worst = std::max(*worst, (replay.state().tip - run.steps[k].true_tip).norm());
    if (mismatches && !replay.state().contacts.empty() &&
        replay.state().contacts[0].sticking != run.steps[k].sticking) {
      ++*mismatches;
    }
  }
  return true;
}

}  // namespace cathplan::testing
