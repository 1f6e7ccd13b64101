// The agreement between equilibria of two solvers (tests/solver): the same active
// contacts, theta to 1e-9 and the contact forces to 1e-9 of the largest (their load on the
// joints where the forces are not determined).
#pragma once

#include <algorithm>
#include <string>

#include <gtest/gtest.h>

#include "solver/equilibrium.h"
#include "tests/contact_fixtures.h"
#include "tests/fixtures.h"

namespace cathplan::testing {

// The agreement: theta (rad) to 1e-9, and the multipliers to 1e-9 of the largest.
constexpr double kThetaAgreement = 1e-9;
constexpr double kForceAgreement = 1e-9;

/// A case of CatheterCases(), validated.
struct Loaded {
  CatheterCase c;
  Model model;
  VectorXd u;
};

inline Loaded Load(int index) {
  Loaded l{CatheterCases()[index], Model(), VectorXd()};
  l.model = Validated(l.c.proto);
  l.u = Eigen::Map<const VectorXd>(l.c.u.data(), l.c.u.size());
  return l;
}

/// sum_k lambda_k grad h_k(theta): the load the contacts put on the joints, unique even when
/// the forces are not (dependent contact gradients).
inline VectorXd ContactLoad(const Model& model, const EquilibriumResult& r) {
  Data data(model);
  ForwardKinematics(model, r.theta, data);
  VectorXd load = VectorXd::Zero(model.num_dofs()), g(model.num_dofs());
  for (int k = 0; k < model.num_contacts(); ++k) {
    ContactGradient(model, data, k, g);
    load += r.contacts[k].force * g;
  }
  return load;
}

inline void ExpectSameEquilibrium(const Loaded& l, const EquilibriumResult& a,
                                  const EquilibriumResult& b) {
  SCOPED_TRACE(std::string(SolverName(a.solver)) + " against " + SolverName(b.solver));
  ASSERT_EQ(a.status, Status::kOk) << a.message;
  ASSERT_EQ(b.status, Status::kOk) << b.message;
  EXPECT_EQ(a.active_contacts(), b.active_contacts());
  EXPECT_LT((a.theta - b.theta).cwiseAbs().maxCoeff(), kThetaAgreement);
  const VectorXd la = a.lambda(), lb = b.lambda();
  if (la.size() == 0) return;
  const double scale = std::max(la.cwiseAbs().maxCoeff(), lb.cwiseAbs().maxCoeff());
  if (l.c.dependent_contacts) {
    const VectorXd load_a = ContactLoad(l.model, a), load_b = ContactLoad(l.model, b);
    EXPECT_LT((load_a - load_b).cwiseAbs().maxCoeff(), kForceAgreement * load_b.cwiseAbs().maxCoeff());
  } else {
    EXPECT_LT((la - lb).cwiseAbs().maxCoeff(), kForceAgreement * scale);
  }
}

}  // namespace cathplan::testing
