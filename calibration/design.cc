// D-optimal experiment design for calibration (calibration.md § design-experiment).
#include <algorithm>
#include <cmath>
#include <random>

#include <Eigen/Cholesky>

#include "calibration/calibrate.h"
#include "kkt/solve.h"

namespace cathplan {
namespace {

// log det(M) by Cholesky; -inf when M is not positive definite.
double LogDet(const MatrixXd& M) {
  Eigen::LLT<MatrixXd> llt(M);
  if (llt.info() != Eigen::Success) return -INFINITY;
  return 2.0 * llt.matrixL().toDenseMatrix().diagonal().array().log().sum();
}

// A current scale from the model: the one at which the most distal actuator's largest coil,
// across the field, bends the chain (its joints' bending compliances in series) by 0.5 rad.
double DefaultMaxCurrent(const Model& model) {
  double compliance = 0.0;
  for (const Vec3& k : model.stiffness) compliance += 1.0 / std::min(k.x(), k.y());
  double moment = 0.0;
  for (const Actuator& a : model.actuators) moment = std::max(moment, a.turns_area.maxCoeff());
  const double B = model.field.norm();
  if (!(moment > 0.0) || !(B > 0.0) || !(compliance > 0.0)) return 1.0;
  return 0.5 / (moment * B * compliance);
}

}  // namespace

bool ExpectedStandardErrors(const CalibrationParameters& params, const std::vector<VectorXd>& currents,
                            double noise, const EquilibriumOptions& options, VectorXd* se,
                            std::vector<bool>* identifiable, double* log_det, std::string* why) {
  std::vector<TipObservation> obs(currents.size());
  for (size_t i = 0; i < currents.size(); ++i) {
    obs[i].u = currents[i];
    obs[i].sigma = noise;
  }
  Simulation sim;
  if (!Simulate(params, params.initial(), obs, true, options, &sim, why)) return false;
  const int P = params.size();
  MatrixXd J(3 * obs.size() + params.num_prior_residuals(), P);
  for (size_t i = 0; i < obs.size(); ++i) J.middleRows(3 * i, 3) = sim.dtip_dp[i] / noise;
  if (params.num_prior_residuals() > 0) {
    VectorXd r;
    MatrixXd Jp;
    params.PriorResiduals(params.initial(), &r, &Jp);
    J.bottomRows(Jp.rows()) = Jp;
  }
  for (int j = 0; j < P; ++j) J.col(j) *= params.info()[j].scale;
  // What the data determine: the rank test on the observations' rows alone.
  std::vector<v1::UnidentifiableDirection> dirs;
  RankTest(J.topRows(3 * obs.size()), params.info(), 1e-7, identifiable, &dirs);
  std::vector<int> free;
  for (int j = 0; j < P; ++j) {
    if ((*identifiable)[j]) free.push_back(j);
  }
  MatrixXd Jf(J.rows(), free.size());
  for (size_t k = 0; k < free.size(); ++k) Jf.col(k) = J.col(free[k]);
  const MatrixXd M = Jf.transpose() * Jf;
  *log_det = LogDet(M);
  se->setZero(P);
  if (!free.empty()) {
    const MatrixXd C = M.ldlt().solve(MatrixXd::Identity(M.rows(), M.cols()));
    for (size_t k = 0; k < free.size(); ++k) (*se)[free[k]] = std::sqrt(C(k, k)) * params.info()[free[k]].scale;
  }
  return true;
}

ExperimentDesign DesignExperiment(const v1::Model& proto, const Model& model,
                                  const DesignOptions& options) {
  ExperimentDesign d;
  std::string why;
  CalibrationParameters params;
  auto fail = [&](Status s, const std::string& m) {
    d.status = s;
    d.message = m;
    return d;
  };
  if (!CalibrationParameters::Create(proto, model, options.groups, &params, &why)) {
    return fail(Status::kInvalidRequest, why);
  }
  if (options.count < 1) return fail(Status::kInvalidRequest, "--count must be >= 1");
  if (3 * options.count + params.num_prior_residuals() <= params.size()) {
    return fail(Status::kInvalidRequest, "--count " + std::to_string(options.count) +
                                             " observations are too few for " +
                                             std::to_string(params.size()) + " parameters");
  }
  if (!(options.max_current >= 0.0) || !std::isfinite(options.max_current)) {
    return fail(Status::kInvalidRequest, "--max-current must be a number >= 0 (A)");
  }
  if (!(options.noise > 0.0)) return fail(Status::kInvalidRequest, "--noise must be > 0 (m)");
  if (model.num_currents() == 0) return fail(Status::kInvalidRequest, "the model has no actuators");
  const double umax = options.max_current > 0.0 ? options.max_current : DefaultMaxCurrent(model);
  const int P = params.size(), M = model.num_currents();

  // Candidates: each an equilibrium from the straight catheter, its information rows.
  std::mt19937 rng(options.seed);
  std::uniform_real_distribution<double> uni(-umax, umax);
  std::vector<VectorXd> cand_u;
  std::vector<MatrixXd> cand_G;
  std::vector<bool> cand_contact;
  for (int c = 0; c < options.candidates; ++c) {
    VectorXd u(M);
    for (int i = 0; i < M; ++i) u[i] = uni(rng);
    std::vector<TipObservation> one(1);
    one[0].u = u;
    one[0].sigma = options.noise;
    Simulation sim;
    if (!Simulate(params, params.initial(), one, true, options.equilibrium, &sim, &why)) continue;
    MatrixXd G = sim.dtip_dp[0] / options.noise;
    for (int j = 0; j < P; ++j) G.col(j) *= params.info()[j].scale;
    cand_u.push_back(u);
    cand_G.push_back(G);
    cand_contact.push_back(sim.in_contact[0]);
  }
  const int K = static_cast<int>(cand_u.size());
  if (K < options.count) {
    return fail(Status::kNotConverged, "only " + std::to_string(K) + " of " +
                                           std::to_string(options.candidates) +
                                           " candidate currents have a stable equilibrium");
  }
  MatrixXd prior = MatrixXd::Zero(P, P);
  if (params.num_prior_residuals() > 0) {
    VectorXd r;
    MatrixXd Jp;
    params.PriorResiduals(params.initial(), &r, &Jp);
    for (int j = 0; j < P; ++j) Jp.col(j) *= params.info()[j].scale;
    prior = Jp.transpose() * Jp;
  }
  // A small ridge keeps log det finite while the design has fewer rows than parameters and
  // for directions no candidate sees (the rank test reports those).
  const MatrixXd ridge = 1e-8 * MatrixXd::Identity(P, P) + prior;
  auto info_of = [&](const std::vector<int>& pick) {
    MatrixXd I = ridge;
    for (int c : pick) I += cand_G[c].transpose() * cand_G[c];
    return I;
  };
  std::vector<int> pick;
  std::vector<bool> used(K, false);
  MatrixXd I = ridge;
  for (int s = 0; s < options.count; ++s) {
    int best = -1;
    double best_val = -INFINITY;
    for (int c = 0; c < K; ++c) {
      if (used[c]) continue;
      const double v = LogDet(I + cand_G[c].transpose() * cand_G[c]);
      if (v > best_val) {
        best_val = v;
        best = c;
      }
    }
    pick.push_back(best);
    used[best] = true;
    I += cand_G[best].transpose() * cand_G[best];
  }
  // Exchange (Fedorov): swap a chosen point for a candidate while log det improves.
  double current = LogDet(info_of(pick));
  for (int pass = 0; pass < 3; ++pass) {
    bool improved = false;
    for (size_t s = 0; s < pick.size(); ++s) {
      const MatrixXd without = info_of(pick) - cand_G[pick[s]].transpose() * cand_G[pick[s]];
      int best = -1;
      double best_val = current;
      for (int c = 0; c < K; ++c) {
        if (used[c]) continue;
        const double v = LogDet(without + cand_G[c].transpose() * cand_G[c]);
        if (v > best_val + 1e-9) {
          best_val = v;
          best = c;
        }
      }
      if (best >= 0) {
        used[pick[s]] = false;
        used[best] = true;
        pick[s] = best;
        current = best_val;
        improved = true;
      }
    }
    if (!improved) break;
  }
  // Both free space and contact, when the pool reaches both.
  if (model.has_surface()) {
    for (bool want : {true, false}) {
      bool have = false;
      for (int c : pick) have = have || cand_contact[c] == want;
      if (have) continue;
      int best = -1, slot = -1;
      double best_val = -INFINITY;
      for (int c = 0; c < K; ++c) {
        if (used[c] || cand_contact[c] != want) continue;
        for (size_t s = 0; s < pick.size(); ++s) {
          std::vector<int> trial = pick;
          trial[s] = c;
          const double v = LogDet(info_of(trial));
          if (v > best_val) {
            best_val = v;
            best = c;
            slot = static_cast<int>(s);
          }
        }
      }
      if (best >= 0) {
        used[pick[slot]] = false;
        used[best] = true;
        pick[slot] = best;
      }
    }
  }
  // Free-space points first, then contact: a sequence that presses onto the surface last.
  std::stable_sort(pick.begin(), pick.end(), [&](int a, int b) { return !cand_contact[a] && cand_contact[b]; });
  for (int c : pick) {
    d.currents.push_back(cand_u[c]);
    d.in_contact.push_back(cand_contact[c]);
  }
  d.info = params.info();
  if (!ExpectedStandardErrors(params, d.currents, options.noise, options.equilibrium,
                              &d.expected_standard_error, &d.identifiable, &d.log_det, &why)) {
    return fail(Status::kNotConverged, "the designed sequence: " + why);
  }
  d.status = Status::kOk;
  d.message = "designed " + std::to_string(d.currents.size()) + " current vectors within |u| <= " +
              std::to_string(umax) + " A from " + std::to_string(K) + " candidates";
  return d;
}

}  // namespace cathplan
