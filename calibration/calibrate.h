// Calibration (calibration.md): fit parameter groups of a model to observed tips by robust
// nonlinear least squares (Ceres), with exact derivatives of every simulated tip by the
// implicit function theorem on the KKT conditions (calibration/parameters.h), a covariance,
// a rank test that names what the data cannot determine, and a D-optimal experiment design.
#pragma once

#include <string>
#include <vector>

#include "calibration/parameters.h"
#include "cathplan/v1/cathplan.pb.h"
#include "solver/equilibrium.h"

namespace cathplan {

/// One observation: currents, the measured tip, its standard deviation (m; 0: the default).
struct TipObservation {
  VectorXd u;
  Vec3 tip = Vec3::Zero();
  double sigma = 0.0;
  int line = 0;  // the CSV line it came from (0: not from a file)
};

/// The groups fitted when none are named: rest-curvature and stiffness, and surface when
/// the model has one. "a,b,c" -> groups (empty: the default).
std::vector<std::string> DefaultCalibrationGroups(const Model& model);
std::vector<std::string> SplitGroups(const std::string& comma_separated, const Model& model);

/// Parses OBS.csv (calibration.md § Observations) for a model with `num_currents` currents.
/// False with *why naming the line that does not parse or has the wrong count.
bool ParseObservationsCsv(const std::string& text, int num_currents, const std::string& name,
                          std::vector<TipObservation>* out, std::string* why);

/// The observations' equilibria at p, each from the previous one (the first from the
/// straight catheter), and with `derivatives` dx/dp (3 x P) of every tip.
struct Simulation {
  std::vector<EquilibriumResult> equilibria;
  std::vector<Vec3> tips;
  std::vector<MatrixXd> dtip_dp;
  std::vector<bool> in_contact;
};
bool Simulate(const CalibrationParameters& params, const VectorXd& p,
              const std::vector<TipObservation>& obs, bool derivatives,
              const EquilibriumOptions& options, Simulation* out, std::string* why);

struct CalibrationOptions {
  std::vector<std::string> groups;
  double noise = 1e-4;      // default sigma (m)
  std::string loss = "huber";  // "huber", "cauchy", "none"
  /// The robust loss's scale on an observation's |residual / sigma| (3 axes): with
  /// sqrt(chi2_3(0.999)) = 4.03 a good observation is down-weighted 1 time in 1000.
  double loss_scale = 4.03;
  int max_iterations = 100;
  /// The rank test: a column-pivoted QR of the Jacobian in parameter scales with unit
  /// columns drops a parameter whose pivot is below this times the largest.
  double rank_tolerance = 1e-7;
  EquilibriumOptions equilibrium;
  bool IsValid(std::string* why) const;
};

struct CalibrationResult {
  Status status = Status::kNotConverged;
  std::string message;
  std::vector<ParameterInfo> info;
  VectorXd initial, value, standard_error;
  std::vector<bool> identifiable;
  MatrixXd correlation;  // of the identifiable parameters
  std::vector<v1::UnidentifiableDirection> unidentifiable;
  std::vector<Vec3> residual_before, residual_after;  // predicted - measured (m)
  std::vector<double> weight;                         // robust weight at the solution
  std::vector<bool> down_weighted, in_contact;
  double rms_before = 0, max_before = 0, rms_after = 0, max_after = 0, residual_scale = 0;
  int iterations = 0;
  double solve_seconds = 0;
  v1::Model fitted;
  std::string loss;
};

/// Fits options.groups of the model (its proto and the validated model) to `obs`.
/// kInvalidRequest with a message for bad input (group, counts, too few observations),
/// kNotConverged when the nominal model's equilibria cannot be simulated.
CalibrationResult Calibrate(const v1::Model& proto, const Model& model,
                            const std::vector<TipObservation>& obs,
                            const CalibrationOptions& options);

/// The report message of calibration.md.
void ToProto(const CalibrationResult& r, v1::CalibrationReport* out);

/// The rank test on J (rows: residuals, columns: parameters in their scales): which
/// parameters are identifiable (a column-pivoted QR keeps the independent ones) and the
/// null directions of the SVD, named.
void RankTest(const MatrixXd& J_scaled, const std::vector<ParameterInfo>& info, double tolerance,
              std::vector<bool>* identifiable, std::vector<v1::UnidentifiableDirection>* directions);

struct DesignOptions {
  std::vector<std::string> groups;
  int count = 20;
  double max_current = 0.0;  // A; 0: the bundled default of 10 A
  int candidates = 300;
  double noise = 1e-4;
  unsigned seed = 1;
  EquilibriumOptions equilibrium;
};

struct ExperimentDesign {
  Status status = Status::kNotConverged;
  std::string message;
  std::vector<VectorXd> currents;
  std::vector<bool> in_contact;
  std::vector<ParameterInfo> info;
  VectorXd expected_standard_error;  // 0 for an unidentifiable parameter
  std::vector<bool> identifiable;
  double log_det = 0.0;              // of the information in parameter scales
};

/// D-optimal current vectors: from random candidates within |u_i| <= max_current (each an
/// equilibrium from the straight catheter), greedy selection then exchange, maximising
/// log det of J^T J in parameter scales. With a surface, both free and contact
/// candidates are in the pool and the design holds at least one of each.
ExperimentDesign DesignExperiment(const v1::Model& proto, const Model& model,
                                  const DesignOptions& options);

/// Expected standard errors (and log det) of a given set of currents for the groups.
bool ExpectedStandardErrors(const CalibrationParameters& params, const std::vector<VectorXd>& currents,
                            double noise, const EquilibriumOptions& options, VectorXd* se,
                            std::vector<bool>* identifiable, double* log_det, std::string* why);

}  // namespace cathplan
